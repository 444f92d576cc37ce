"""Disturbance models: the external force (world NED, N) and moment (body FRD, N m) at time t.

Profiles (SIM_DIST_TYPE): 0 none; 1 the paper's case c, eqs. (55)-(56), with
F_delta = m [sin t + 2, cos t + 2, sin t + 2] (m the true mass) and
M_delta = [0.3 sin(0.5 t) + 0.6, 0.3 cos(0.5 t) + 0.6, 0.3 sin t + 0.6]; 2 constant
(SIM_DIST_FX..MZ); 3 gusts: a horizontal "1-cos" gust (the discrete gust shape of
MIL-F-8785C) of peak SIM_GUST_AMP newtons towards SIM_GUST_DIR, lasting SIM_GUST_LEN seconds
and repeating every SIM_GUST_PER seconds, on top of the constant part. All are scaled by
SIM_DIST_SCALE. Pure functions of time and the profile's parameters (``profile(row)``).
"""

from __future__ import annotations

import math

from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)
from tiltsitl.base.params import DIST_CONSTANT, DIST_GUST, DIST_PAPER, ROW

_TYPE, _SCALE = ROW.SIM_DIST_TYPE, ROW.SIM_DIST_SCALE
_FX, _MX = ROW.SIM_DIST_FX, ROW.SIM_DIST_MX
_GA, _GP, _GL, _GD = ROW.SIM_GUST_AMP, ROW.SIM_GUST_PER, ROW.SIM_GUST_LEN, ROW.SIM_GUST_DIR
_MASS, _MSCALE = ROW.mass_kg, ROW.SIM_MASS_SCALE


@jit
def gust_shape(t, period, length):
    """1-cos gust: 0 .. 1 .. 0 over ``length`` seconds, starting every ``period`` seconds."""
    tau = t % period
    if tau >= length:
        return 0.0
    return 0.5 * (1.0 - math.cos(2.0 * math.pi * tau / length))


@jit
def profile(row):
    """The disturbance's parameters from the row, once: (kind, scale, true mass, constant force,
    constant moment, (gust amplitude N, period s, length s, direction rad))."""
    return (int(row[_TYPE]), row[_SCALE], row[_MASS] * row[_MSCALE],
            (row[_FX], row[_FX + 1], row[_FX + 2]), (row[_MX], row[_MX + 1], row[_MX + 2]),
            (row[_GA], row[_GP], row[_GL], row[_GD]))


@jit
def paper(prof, sin_t, cos_t, sin_half_t, cos_half_t):
    """Case c's disturbance, eqs. (55)-(56), from the sines and cosines of t and t / 2."""
    s, m = prof[1], prof[2]
    F = (s * m * (sin_t + 2.0), s * m * (cos_t + 2.0), s * m * (sin_t + 2.0))                    # eq. (55)
    M = (s * (0.3 * sin_half_t + 0.6), s * (0.3 * cos_half_t + 0.6), s * (0.3 * sin_t + 0.6))  # eq. (56)
    return F, M


@jit
def rk4_rotations(h):
    """(cos, sin) of the angles by which t and t / 2 advance over half and a whole RK4 step of h seconds."""
    return ((math.cos(0.5 * h), math.sin(0.5 * h)), (math.cos(h), math.sin(h)),
            (math.cos(0.25 * h), math.sin(0.25 * h)), (math.cos(0.5 * h), math.sin(0.5 * h)))


@jit
def _advance_angle(s, c, rot):
    """sin and cos of (x + a) from those of x and of a: the angle-addition formulas."""
    return s * rot[0] + c * rot[1], c * rot[0] - s * rot[1]


@jit
def disturbance_rk4(prof, t, h, rot):
    """The disturbance at t, t + h/2 and t + h of one RK4 step (``rot`` = rk4_rotations(h)). The paper's
    profile takes its sines once, at t, and advances them by the angle-addition formulas: equal to
    evaluating at each point up to rounding, at half the cost of the sines."""
    if prof[0] != DIST_PAPER:
        return disturbance_of(prof, t), disturbance_of(prof, t + 0.5 * h), disturbance_of(prof, t + h)
    s1, c1 = math.sin(t), math.cos(t)
    s5, c5 = math.sin(0.5 * t), math.cos(0.5 * t)
    s1m, c1m = _advance_angle(s1, c1, rot[0])
    s1e, c1e = _advance_angle(s1, c1, rot[1])
    s5m, c5m = _advance_angle(s5, c5, rot[2])
    s5e, c5e = _advance_angle(s5, c5, rot[3])
    return (paper(prof, s1, c1, s5, c5), paper(prof, s1m, c1m, s5m, c5m), paper(prof, s1e, c1e, s5e, c5e))


@jit
def disturbance(row, t):
    """(F_delta world N, M_delta body N m) as two 3-tuples."""
    return disturbance_of(profile(row), t)


@jit
def disturbance_of(prof, t):
    """``disturbance`` from the profile's parameters (``profile(row)``)."""
    kind, s = prof[0], prof[1]
    if kind == DIST_PAPER:
        return paper(prof, math.sin(t), math.cos(t), math.sin(0.5 * t), math.cos(0.5 * t))
    if kind == DIST_CONSTANT or kind == DIST_GUST:
        Fc, Mc = prof[3], prof[4]
        F = (s * Fc[0], s * Fc[1], s * Fc[2])
        M = (s * Mc[0], s * Mc[1], s * Mc[2])
        if kind == DIST_GUST:
            amp, period, length, d = prof[5]  # d in radians (the parameter is in degrees, converted in the row)
            g = s * amp * gust_shape(t, period, length)
            F = (F[0] + g * math.cos(d), F[1] + g * math.sin(d), F[2])
        return F, M
    return (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
