"""Outer loops: position -> desired velocity (eq. 15), attitude -> desired body rate (eqs. 22-23).

Each returns the desired value and its exact time derivative, computed from the measured
state and the reference (never by differencing measurements): the inner loops' derivative
term needs it (docs/control.md).
"""

from __future__ import annotations

from tiltsitl.base import math3d as m3
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)


@jit
def position_loop(k, p_d, v_ref, a_ref, p, v, feed_forward):
    """v_d = K p_e (eq. 15) [+ v_ref]; returns (v_d, v_d_dot), world NED.

    d/dt v_d = K (p_d_dot - v) [+ a_ref]: the reference velocity v_ref is p_d_dot."""
    ff = 1.0 if feed_forward else 0.0
    v_d = (k[0] * (p_d[0] - p[0]) + ff * v_ref[0],
           k[1] * (p_d[1] - p[1]) + ff * v_ref[1],
           k[2] * (p_d[2] - p[2]) + ff * v_ref[2])
    v_d_dot = (k[0] * (v_ref[0] - v[0]) + ff * a_ref[0],
               k[1] * (v_ref[1] - v[1]) + ff * a_ref[1],
               k[2] * (v_ref[2] - v[2]) + ff * a_ref[2])
    return v_d, v_d_dot


@jit
def attitude_loop(k_q, q_d, w_ref, w_ref_dot, q, w, feed_forward):
    """omega_d = + k_q sign(q_0e) q_ve with q_e = q^-1 o q_d (eqs. 22-23, sign as corrected in
    docs/paper-corrections.md) [+ R(q_e) w_ref]; returns (omega_d, omega_d_dot), body FRD.

    The reference turns at body rate w_ref (q_d_dot = 1/2 q_d o w_ref), so
    q_e_dot = 1/2 q_e o w_ref - 1/2 w o q_e (eq. 48 with the reference's motion kept)."""
    q_e = m3.qmul(m3.qconj(q), q_d)
    sgn = 1.0 if q_e[0] >= 0.0 else -1.0
    a = m3.qmul(q_e, m3.qvec(w_ref))
    b = m3.qmul(m3.qvec(w), q_e)
    q_e_dot = (0.5 * (a[0] - b[0]), 0.5 * (a[1] - b[1]), 0.5 * (a[2] - b[2]), 0.5 * (a[3] - b[3]))
    g = k_q * sgn
    w_d = (g * q_e[1], g * q_e[2], g * q_e[3])
    w_d_dot = (g * q_e_dot[1], g * q_e_dot[2], g * q_e_dot[3])
    if feed_forward:
        # the reference's rate seen in the body frame, R(q_e) w_ref, and its derivative
        qi = m3.qconj(q_e)
        ff = m3.rotate(q_e, w_ref)
        d1 = m3.qmul(m3.qmul(q_e_dot, m3.qvec(w_ref)), qi)
        d2 = m3.rotate(q_e, w_ref_dot)
        d3 = m3.qmul(m3.qmul(q_e, m3.qvec(w_ref)), m3.qconj(q_e_dot))
        w_d = m3.add(w_d, ff)
        w_d_dot = (w_d_dot[0] + d1[1] + d2[0] + d3[1],
                   w_d_dot[1] + d1[2] + d2[1] + d3[2],
                   w_d_dot[2] + d1[3] + d2[2] + d3[3])
    return w_d, w_d_dot
