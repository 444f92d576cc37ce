"""LQR with integral action (LQI) on the feedback-linearised fully actuated vehicle.

Why LQR and not INDI: on this vehicle the nominal model inverts exactly (F = m (u_p - g e_3), M = J u_w +
W x J W: the rotors make any wrench at any attitude), which leaves every axis a double integrator; with the
integral of the error added (so a steady disturbance leaves no offset), a triple integrator. The LQR is the
optimal linear law for it (B. D. O. Anderson, J. B. Moore, "Optimal Control: Linear Quadratic Methods",
1990, ch. 3 and 5), and for a chain of integrators the Riccati solution has a closed form: the closed loop's
characteristic polynomial s^3 + a2 s^2 + a1 s + a0 is the stable spectral factor of
    r p(s) p(-s) = r (-s^6) + q2 s^4 - q1 s^2 + q0     (the return-difference equality, ch. 5.2)
so a0 = sqrt(q0 / r), a1^2 - 2 a0 a2 = q1 / r, a2^2 - 2 a1 = q2 / r, and u = a0 int(e) + a1 e + a2 e_dot
(e = reference - state) is the LQR gain K = R^-1 B^T P. No Riccati solver runs in the kernel, and the gains
follow --param at run time. INDI instead needs the measured angular acceleration, which the simulated
sensors do not give (the gyroscope only; differencing it amplifies the noise the sensors add).

The integrals are conditional (observe): an axis whose wanted force or moment the rotors did not deliver
stops integrating, so saturation does not wind them up. Attitude: the rotation vector 2 sgn(w_e) v_e of
q_e = q_ref^-1 o q, per body axis.
"""

import math

import numba as nb

from tiltsitl.base import math3d as m3
from tiltsitl.control import userlib as ul
from tiltsitl.control.user import Controller, Parameter

# memory: integrals of the position and attitude errors, the wrench asked for and the errors it came from,
# the gains and the weights they were solved for (32 entries)
INT_P, INT_R, WANTED, ERR, GAINS, WEIGHTS, READY = 0, 3, 6, 12, 18, 24, 31
LOST_REL, LOST_ABS = 1e-6, 1e-9   # |wanted - applied| above which an axis counts as not delivered


@nb.njit(cache=True)
def lqi_gains(q0, q1, q2, r):
    """(a0, a1, a2) of the LQR of the triple integrator with state weights (q0, q1, q2) and input weight r:
    the stable spectral factor (module docstring), its two coupled equations solved by fixed point."""
    c0, c1, c2 = q0 / r, q1 / r, q2 / r
    a0 = math.sqrt(c0)
    # from above the root (each weight's own answer added: with q0 alone the poles are Butterworth's, a2 =
    # 2 a0^(1/3)), so that the iteration cannot settle on the trivial root a1 = a2 = 0 of q1 = q2 = 0
    a2 = math.sqrt(c2) + 2.0 * a0 ** (1.0 / 3.0) + math.sqrt(2.0) * c1 ** 0.25
    a1 = 0.0
    for _ in range(200):
        a1 = math.sqrt(c1 + 2.0 * a0 * a2)
        a2n = math.sqrt(c2 + 2.0 * a1)
        if abs(a2n - a2) <= 1e-15 * a2n:
            a2 = a2n
            break
        a2 = a2n
    return a0, math.sqrt(c1 + 2.0 * a0 * a2), a2


@nb.njit(cache=True)
def gains(params, memory):
    """The translational and rotational gains, solved again only when the weights change (kept in memory)."""
    same = memory[READY] == 1.0
    for i in range(7):
        same = same and memory[WEIGHTS + i] == params[i]
    if not same:
        gt = lqi_gains(params[0], params[1], params[2], params[6])
        gr = lqi_gains(params[3], params[4], params[5], params[6])
        ul.put(memory, GAINS, gt)
        ul.put(memory, GAINS + 3, gr)
        for i in range(7):
            memory[WEIGHTS + i] = params[i]
        memory[READY] = 1.0
    return ul.vec3(memory, GAINS), ul.vec3(memory, GAINS + 3)


@nb.njit(cache=True)
def attitude_errors(state, reference):
    """(rotation vector of the reference relative to the body (rad), rate error, the reference's rate
    derivative), body FRD."""
    q_e, w_ref, w_ref_dot = ul.attitude_reference(state, reference)
    s = -2.0 if q_e[0] >= 0.0 else 2.0   # e = reference - state: minus the body's rotation from the reference
    e_r = (s * q_e[1], s * q_e[2], s * q_e[3])
    e_w = m3.sub(m3.rotate_inv(q_e, w_ref), ul.vec3(state, ul.OMEGA))
    return e_r, e_w, m3.rotate_inv(q_e, w_ref_dot)


def control(t, state, reference, dt, airframe, params, memory, wrench):
    (a0, a1, a2), (b0, b1, b2) = gains(params, memory)
    m, g = airframe[ul.MASS], airframe[ul.GRAVITY]
    e_p, e_v, a_ref = ul.translation_errors(state, reference)
    e_r, e_w, w_ref_dot = attitude_errors(state, reference)
    w = ul.vec3(state, ul.OMEGA)
    gyro = ul.gyroscopic(airframe, w)
    for i in range(3):
        wrench[i] = m * (a_ref[i] + a0 * memory[INT_P + i] + a1 * e_p[i] + a2 * e_v[i])
        u = w_ref_dot[i] + b0 * memory[INT_R + i] + b1 * e_r[i] + b2 * e_w[i]
        wrench[3 + i] = airframe[ul.INERTIA + i] * u + gyro[i]
    wrench[2] -= m * g
    for i in range(6):
        memory[WANTED + i] = wrench[i]
    ul.put(memory, ERR, e_p)
    ul.put(memory, ERR + 3, e_r)


def observe(t, state, dt, airframe, params, memory, applied):
    """Integrate the errors of this step (forward Euler), except on an axis the rotors did not deliver in
    the direction the integral would push (conditional integration: no wind-up in saturation)."""
    for block in range(2):   # force (world), then moment (body)
        j = 3 * block
        wanted = ul.vec3(memory, WANTED + j)
        tol = LOST_REL * m3.norm(wanted) + LOST_ABS
        for i in range(3):
            lost = wanted[i] - applied[j + i]
            err = memory[ERR + j + i]
            if not (abs(lost) > tol and lost * err > 0.0):
                memory[INT_P + j + i] += dt * err


CONTROLLER = Controller(
    name="LQR (LQI)",
    control=control,
    observe=observe,
    params=(
        Parameter("LQR_Q_IP", 8.0, 0.0, 1e6, "1/(m^2 s^2)", "weight of the integral of the position error"),
        Parameter("LQR_Q_P", 40.0, 0.0, 1e6, "1/m^2", "weight of the position error"),
        Parameter("LQR_Q_V", 10.0, 0.0, 1e6, "s^2/m^2", "weight of the velocity error"),
        Parameter("LQR_Q_IR", 2000.0, 0.0, 1e8, "1/(rad^2 s^2)", "weight of the integral of the attitude error"),
        Parameter("LQR_Q_R", 10000.0, 0.0, 1e8, "1/rad^2", "weight of the attitude error"),
        Parameter("LQR_Q_W", 200.0, 0.0, 1e8, "s^2/rad^2", "weight of the body-rate error"),
        Parameter("LQR_R", 1.0, 1e-6, 1e6, "s^4", "weight of the commanded acceleration (per unit mass/inertia)"),
    ),
)
