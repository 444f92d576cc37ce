"""Disturbance models: the external force (world NED, N) and moment (body FRD, N m) at time t.

Profiles (SIM_DIST_TYPE): 0 none; 1 the paper's case c, eqs. (55)-(56), with
F_delta = m [sin t + 2, cos t + 2, sin t + 2] (m the true mass) and
M_delta = [0.3 sin(0.5 t) + 0.6, 0.3 cos(0.5 t) + 0.6, 0.3 sin t + 0.6]; 2 constant
(SIM_DIST_FX..MZ); 3 gusts: a horizontal "1-cos" gust (the discrete gust shape of
MIL-F-8785C) of peak SIM_GUST_AMP newtons towards SIM_GUST_DIR, lasting SIM_GUST_LEN seconds
and repeating every SIM_GUST_PER seconds, on top of the constant part. All are scaled by
SIM_DIST_SCALE. Pure functions of time and the parameter row.
"""

from __future__ import annotations

import math

from .math3d import jit
from .params import DIST_CONSTANT, DIST_GUST, DIST_PAPER, ROW

_TYPE, _SCALE = ROW.col.SIM_DIST_TYPE, ROW.col.SIM_DIST_SCALE
_FX, _MX = ROW.col.SIM_DIST_FX, ROW.col.SIM_DIST_MX
_GA, _GP, _GL, _GD = ROW.col.SIM_GUST_AMP, ROW.col.SIM_GUST_PER, ROW.col.SIM_GUST_LEN, ROW.col.SIM_GUST_DIR
_MASS, _MSCALE = ROW.col.mass_kg, ROW.col.SIM_MASS_SCALE


@jit
def gust_shape(t, period, length):
    """1-cos gust: 0 .. 1 .. 0 over ``length`` seconds, starting every ``period`` seconds."""
    tau = t % period
    if tau >= length:
        return 0.0
    return 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / length))


@jit
def disturbance(row, t):
    """(F_delta world N, M_delta body N m) as two 3-tuples."""
    kind = int(row[_TYPE])
    s = row[_SCALE]
    if kind == DIST_PAPER:
        m = row[_MASS] * row[_MSCALE]
        st = math.sin(t)
        F = (s * m * (st + 2.0), s * m * (math.cos(t) + 2.0), s * m * (st + 2.0))          # eq. (55)
        M = (s * (0.3 * math.sin(0.5 * t) + 0.6), s * (0.3 * math.cos(0.5 * t) + 0.6),
             s * (0.3 * st + 0.6))                                                        # eq. (56)
        return F, M
    if kind == DIST_CONSTANT or kind == DIST_GUST:
        F = (s * row[_FX], s * row[_FX + 1], s * row[_FX + 2])
        M = (s * row[_MX], s * row[_MX + 1], s * row[_MX + 2])
        if kind == DIST_GUST:
            g = s * row[_GA] * gust_shape(t, row[_GP], row[_GL])
            d = row[_GD]  # radians inside (the parameter is in degrees, converted when the row is built)
            F = (F[0] + g * math.cos(d), F[1] + g * math.sin(d), F[2])
        return F, M
    return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
