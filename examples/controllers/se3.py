"""Geometric tracking control on SE(3) (T. Lee, M. Leok, N. H. McClamroch, "Geometric tracking control of a
quadrotor UAV on SE(3)", IEEE CDC 2010, eqs. (15)-(16) and the errors (6)-(11)), adapted to full actuation.

Lee's quadrotor can only push along its body axis, so the paper projects the wanted force on R e_3 and makes
the desired attitude out of it. This vehicle tilts its rotors and makes any force at any attitude, so the
whole wanted force is the command and the attitude reference is the mission's own:
    e_x = p - p_d,  e_v = v - v_d                                                       (Lee eqs. 6-7)
    F   = -k_x e_x - k_v e_v - m g e_3 + m a_d                          world NED (Lee eq. 15, unprojected)
    e_R = 1/2 (R_d^T R - R^T R_d)^v = 2 w_e v_e,   q_e = q_d^-1 o q                        (Lee eq. 10)
    e_W = W - R^T R_d W_d                                                                  (Lee eq. 11)
    M   = -k_R e_R - k_W e_W + W x J W - J (W^ R^T R_d W_d - R^T R_d W_d')             body FRD (Lee eq. 16)
with force and moment feed-forward (m a_d; the gyroscopic and reference-acceleration terms). The gains are
per unit mass and inertia here (k_x = m GEO_KX, k_R = J_ii GEO_KR per axis), so they keep their meaning on
another airframe. No integral and no observer: what a disturbance does to it is the comparison's point.
"""

from tiltsitl.base import math3d as m3
from tiltsitl.control import userlib as ul
from tiltsitl.control.user import Controller, Parameter


def control(t, state, reference, dt, airframe, params, memory, wrench):
    kx, kv, kR, kW = params[0], params[1], params[2], params[3]
    m, g = airframe[ul.MASS], airframe[ul.GRAVITY]
    e_p, e_v, a_d = ul.translation_errors(state, reference)   # p_d - p = -e_x, v_d - v = -e_v
    for i in range(3):
        wrench[i] = m * (kx * e_p[i] + kv * e_v[i] + a_d[i])
    wrench[2] -= m * g
    q_e, W_d, W_d_dot = ul.attitude_reference(state, reference)
    W = ul.vec3(state, ul.OMEGA)
    e_R = m3.scale(2.0 * q_e[0], (q_e[1], q_e[2], q_e[3]))   # sin(angle) axis: Lee's e_R
    W_d_body = m3.rotate_inv(q_e, W_d)                        # R^T R_d W_d
    e_W = m3.sub(W, W_d_body)
    J = ul.vec3(airframe, ul.INERTIA)
    gyro = ul.gyroscopic(airframe, W)
    ff = m3.sub(m3.cross(W, W_d_body), m3.rotate_inv(q_e, W_d_dot))   # W^ R^T R_d W_d - R^T R_d W_d'
    for i in range(3):
        wrench[3 + i] = J[i] * (-kR * e_R[i] - kW * e_W[i] - ff[i]) + gyro[i]


CONTROLLER = Controller(
    name="geometric SE(3)",
    control=control,
    params=(
        Parameter("GEO_KX", 9.0, 0.0, 1000.0, "1/s^2", "position gain k_x / m (Lee eq. 15)"),
        Parameter("GEO_KV", 6.0, 0.0, 1000.0, "1/s", "velocity gain k_v / m (Lee eq. 15)"),
        Parameter("GEO_KR", 100.0, 0.0, 10000.0, "1/s^2", "attitude gain k_R / J (Lee eq. 16)"),
        Parameter("GEO_KW", 20.0, 0.0, 1000.0, "1/s", "angular-velocity gain k_W / J (Lee eq. 16)"),
    ),
)
