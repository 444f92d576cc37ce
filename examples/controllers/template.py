"""A controller for tiltsitl, from the template: copy this file, change ``control`` (and ``observe``), fly it.

    tiltsitl simulate case_c --controller examples/controllers/template.py
    tiltsitl serve --controller examples/controllers/template.py
    tiltsitl sweep case_c --controller examples/controllers/template.py --vary TPL_KP=2:8:4

The contract (docs/controllers.md, tiltsitl/control/user.py): numba compiles ``control`` and ``observe`` in
nopython mode and the simulator's kernel calls them every control period: arrays in, the wanted wrench out,
SI units, world NED and body FRD. Helpers they call must be numba functions (``tiltsitl.control.userlib``
has the usual ones); module-level numbers are frozen in at compile time, so what a user tunes goes in
``params``.

This one is a full-pose PD with gravity and rigid-body feed-forward for the fully actuated vehicle:
    F = m (a_ref + k_p (p_ref - p) + k_d (v_ref - v) - g e_3)                          world NED, N
    M = J (-k_R 2 sgn(w_e) v_e - k_w (omega - R_e^T omega_ref)) + omega x J omega       body FRD, N m
with q_e = q_ref^-1 o q = (w_e, v_e) the attitude error and R_e its rotation.
"""

from tiltsitl.base import math3d as m3
from tiltsitl.control import userlib as ul
from tiltsitl.control.user import Controller, Parameter


def control(t, state, reference, dt, airframe, params, memory, wrench):
    """Write the wanted wrench: wrench[0:3] force NED (N), wrench[3:6] moment FRD (N m)."""
    kp, kd, kr, kw = params[0], params[1], params[2], params[3]
    m, g = airframe[ul.MASS], airframe[ul.GRAVITY]
    e_p, e_v, a_ref = ul.translation_errors(state, reference)
    for i in range(3):
        wrench[i] = m * (a_ref[i] + kp * e_p[i] + kd * e_v[i])
    wrench[2] -= m * g
    q_e, w_ref, _ = ul.attitude_reference(state, reference)
    s = 2.0 if q_e[0] >= 0.0 else -2.0   # the shorter way round
    w = ul.vec3(state, ul.OMEGA)
    e_w = m3.sub(w, m3.rotate_inv(q_e, w_ref))
    gyro = ul.gyroscopic(airframe, w)
    for i in range(3):
        wrench[3 + i] = airframe[ul.INERTIA + i] * (-kr * s * q_e[1 + i] - kw * e_w[i]) + gyro[i]


def observe(t, state, dt, airframe, params, memory, applied):
    """After the allocation: ``applied`` is what the rotors were commanded to make of the wrench (force NED,
    moment FRD). A PD remembers nothing; an observer or an integrator updates ``memory`` here."""
    return None


CONTROLLER = Controller(
    name="template PD",
    control=control,
    observe=observe,
    params=(
        Parameter("TPL_KP", 9.0, 0.0, 1000.0, "1/s^2", "position stiffness k_p"),
        Parameter("TPL_KD", 6.0, 0.0, 1000.0, "1/s", "velocity damping k_d"),
        Parameter("TPL_KR", 100.0, 0.0, 10000.0, "1/s^2", "attitude stiffness k_R (on the rotation angle)"),
        Parameter("TPL_KW", 20.0, 0.0, 1000.0, "1/s", "body-rate damping k_w"),
    ),
)
