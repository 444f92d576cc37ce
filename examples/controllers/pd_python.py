"""The template's PD as plain Python for ``--python`` (no numba: a law that numba cannot compile, a scipy
call or a neural-network policy, is written the same way). Slower than compiled by about a hundred times,
one vehicle only (tiltsitl simulate); docs/controllers.md.

    tiltsitl simulate case_c --controller examples/controllers/pd_python.py --python
"""

from tiltsitl.control.user import Controller, Parameter


def control(t, state, reference, dt, airframe, params, memory, wrench):
    kp, kd, kr, kw = params[0], params[1], params[2], params[3]
    m, g = airframe[0], airframe[7]
    x = state.tolist()    # Python floats: cheaper to read than NumPy scalars
    r = reference.tolist()
    wrench[0] = m * (r[6] + kp * (r[0] - x[0]) + kd * (r[3] - x[3]))
    wrench[1] = m * (r[7] + kp * (r[1] - x[1]) + kd * (r[4] - x[4]))
    wrench[2] = m * (r[8] + kp * (r[2] - x[2]) + kd * (r[5] - x[5]) - g)
    # q_e = q_ref^-1 o q (reference 9:13, state 6:10), its vector part the shorter way round
    a0, a1, a2, a3 = r[9], -r[10], -r[11], -r[12]
    b0, b1, b2, b3 = x[6], x[7], x[8], x[9]
    w = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    e = (a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2, a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
         a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)
    s = 2.0 if w >= 0.0 else -2.0
    wx, wy, wz = x[10], x[11], x[12]
    jx, jy, jz = airframe[1], airframe[2], airframe[3]
    wrench[3] = jx * (-kr * s * e[0] - kw * wx) + (wy * jz * wz - wz * jy * wy)
    wrench[4] = jy * (-kr * s * e[1] - kw * wy) + (wz * jx * wx - wx * jz * wz)
    wrench[5] = jz * (-kr * s * e[2] - kw * wz) + (wx * jy * wy - wy * jx * wx)


CONTROLLER = Controller(
    name="PD in Python",
    control=control,
    params=(
        Parameter("PYPD_KP", 9.0, 0.0, 1000.0, "1/s^2", "position stiffness k_p"),
        Parameter("PYPD_KD", 6.0, 0.0, 1000.0, "1/s", "velocity damping k_d"),
        Parameter("PYPD_KR", 100.0, 0.0, 10000.0, "1/s^2", "attitude stiffness k_R"),
        Parameter("PYPD_KW", 20.0, 0.0, 1000.0, "1/s", "body-rate damping k_w"),
    ),
)
