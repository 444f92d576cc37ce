"""The paper's cascade, shared by its two controllers (ESO-PD and the baseline PID): their parameters read
from the row, the outer loops (eqs. 15, 22-23) and the inner PD laws (eqs. 16, 24 with 21, 29).

What differs between the two is the compensation of the disturbance (``eso_pd``, ``pid``). Every function
is compiled on its own and inlined by LLVM into the core's step (math3d: why), so this split costs nothing.
"""

from __future__ import annotations

import collections

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import ATT_MODE_ATTITUDE, POS_MODE_ACCELERATION, POS_MODE_ALTITUDE, POS_MODE_POSITION
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)
from tiltsitl.base.params import ALLOC_CONSTRAINED, CTL_PID, ROW
from tiltsitl.control.inner import pd_law
from tiltsitl.control.outer import attitude_loop, position_loop

# The cascade's parameters, read from the row once per call of the core (numba builds the tuple in compiled
# code; the step then passes scalars and tuples, never arrays).
Gains = collections.namedtuple("Gains", [
    "pid", "ff_vel", "ff_rate",   # baseline PID instead of ESO-PD; velocity and rate feed-forward
    "K", "k_q",                   # outer loops (eqs. 15, 23)
    "kvp", "kvd", "kwp", "kwd",   # inner PD loops (eqs. 16, 24)
    "fb1", "fb2", "mb1", "mb2",   # observer gains (eqs. 19, 27)
    "ki_v", "ki_w",               # the PID's integral gains
    "constrained",                # CTL_ALLOC: the rotor limits as constraints (allocation.constrained)
    "w_f", "w_m",                 # its weights on force and moment errors (CTL_ALLOC_WF, CTL_ALLOC_WM)
])


@jit
def _row3(row, i):
    return (row[i], row[i + 1], row[i + 2])


@jit
def gains(row):
    """The cascade's Gains of a parameter row."""
    bw = row[ROW.ESO_BW_SCALE]  # 1.0 by default: the products are the gains themselves, bit for bit
    return Gains(int(row[ROW.CTL_TYPE]) == CTL_PID, row[ROW.CTL_FF_VEL] != 0.0, row[ROW.CTL_FF_RATE] != 0.0,
                 _row3(row, ROW.POS_K_X), row[ROW.ATT_K_Q],
                 _row3(row, ROW.VEL_KP_X), _row3(row, ROW.VEL_KD_X), _row3(row, ROW.RATE_KP_X),
                 _row3(row, ROW.RATE_KD_X),
                 bw * row[ROW.ESO_F_B1], bw * bw * row[ROW.ESO_F_B2],
                 bw * row[ROW.ESO_M_B1], bw * bw * row[ROW.ESO_M_B2],
                 row[ROW.PID_VEL_KI], row[ROW.PID_RATE_KI],
                 int(row[ROW.CTL_ALLOC]) == ALLOC_CONSTRAINED, row[ROW.CTL_ALLOC_WF], row[ROW.CTL_ALLOC_WM])


@jit
def outer_loops(gains, s, body):
    """(v_d, v_d_dot, omega_d, omega_d_dot) from the setpoint's modes (eqs. 15, 22-23)."""
    p, v, q, w = body
    v_ref, a_ref = s.vel_ned_m_s, s.acc_ned_m_s2
    w_ref, w_ref_dot = s.omega_frd_rad_s, s.omega_dot_rad_s2
    if s.pos_mode == POS_MODE_POSITION:
        v_d, v_d_dot = position_loop(gains.K, s.pos_ned_m, v_ref, a_ref, p, v, gains.ff_vel)
    elif s.pos_mode == POS_MODE_ALTITUDE:
        # the position loop on z only: horizontally nothing is asked of the velocity (its error is zero)
        v_z, v_z_dot = position_loop(gains.K, s.pos_ned_m, v_ref, a_ref, p, v, gains.ff_vel)
        v_d, v_d_dot = (v[0], v[1], v_z[2]), (a_ref[0], a_ref[1], v_z_dot[2])
    else:
        v_d, v_d_dot = v_ref, a_ref
    if s.att_mode == ATT_MODE_ATTITUDE:
        w_d, w_d_dot = attitude_loop(gains.k_q, s.quat, w_ref, w_ref_dot, q, w, gains.ff_rate)
    else:
        w_d, w_d_dot = w_ref, w_ref_dot
    return v_d, v_d_dot, w_d, w_d_dot


@jit
def loops(gains, s, body):
    """(the outer loops' targets (v_d, v_d_dot, omega_d, omega_d_dot), v_e, w_e, F0, M0): what both of the
    paper's controllers compute before their compensations."""
    ref = outer_loops(gains, s, body)
    v_e, w_e, F0, M0 = pd_terms(gains, s, body, ref)
    return ref, v_e, w_e, F0, M0


@jit
def pd_terms(gains, s, body, ref):
    """(v_e, w_e, F0, M0): the inner loops' errors and their PD laws (eqs. 16, 24 solved with the reduced
    dynamics 21, 29), per unit mass and inertia; the acceleration mode's F0 is the setpoint's acceleration."""
    v, w = body[1], body[3]
    v_d, v_d_dot, w_d, w_d_dot = ref
    v_e, w_e = m3.sub(v_d, v), m3.sub(w_d, w)
    if s.pos_mode == POS_MODE_ACCELERATION:
        F0 = s.acc_ned_m_s2
    elif s.pos_mode == POS_MODE_ALTITUDE:
        F0z = pd_law(gains.kvp, gains.kvd, v_e, v_d_dot)
        F0 = (s.acc_ned_m_s2[0], s.acc_ned_m_s2[1], F0z[2])
    else:
        F0 = pd_law(gains.kvp, gains.kvd, v_e, v_d_dot)
    M0 = pd_law(gains.kwp, gains.kwd, w_e, w_d_dot)
    return v_e, w_e, F0, M0
