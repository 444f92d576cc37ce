"""Rigid-body dynamics of the vehicle (eqs. 4-8, 12) with the exact rotor wrench, RK4, and the ground.

State (p, v, q, omega): position and velocity in world NED, attitude q (body FRD -> world),
body rate in FRD. The rotors' wrench comes from their actual speeds and tilts through the
rotor frames themselves (eqs. 1, 2, 6, 10, 11): no allocation matrix is involved, so that the
allocation can be checked against the plant.
"""

from __future__ import annotations

import math

from tiltsitl.base import math3d as m3
from tiltsitl.base.airframe import ROTOR_AZIMUTH_RAD, ROTOR_SPIN
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)
from tiltsitl.base.params import ROW

_COS = tuple(math.cos(a) for a in ROTOR_AZIMUTH_RAD)
_SIN = tuple(math.sin(a) for a in ROTOR_AZIMUTH_RAD)
_SPIN = tuple(float(s) for s in ROTOR_SPIN)
_ARM, _KF, _CD = ROW.arm_m, ROW.kf_n_s2, ROW.cd_m


@jit
def rotor_geometry(row):
    """(arm l m, k_f N s^2, c_d m) of the parameter row: what the rotor wrench needs."""
    return row[_ARM], row[_KF], row[_CD]


@jit
def rotor_wrench(row, motor_rad_s, tilt_rad):
    """Body force and moment (FRD) of the four rotors at the given speeds and tilts (eqs. 6, 10, 11)."""
    return rotor_wrench_at(rotor_geometry(row), motor_rad_s, tilt_rad)


@jit
def rotor_wrench_at(geometry, motor_rad_s, tilt_rad):
    """``rotor_wrench`` from ``rotor_geometry``."""
    return rotor_wrench_trig(geometry, motor_rad_s,
                             (math.sin(tilt_rad[0]), math.sin(tilt_rad[1]), math.sin(tilt_rad[2]), math.sin(tilt_rad[3])),
                             (math.cos(tilt_rad[0]), math.cos(tilt_rad[1]), math.cos(tilt_rad[2]), math.cos(tilt_rad[3])))


@jit
def rotor_wrench_trig(geometry, motor_rad_s, sin_tilt, cos_tilt):
    """``rotor_wrench`` from ``rotor_geometry`` and the sines and cosines of the tilts (the allocation
    knows them without trigonometry). Speeds, sines and cosines: 4-tuples or arrays."""
    l, kf, cd = geometry
    Fx = Fy = Fz = Mx = My = Mz = 0.0
    for k in range(4):
        f = kf * motor_rad_s[k] * motor_rad_s[k]
        sa, ca = sin_tilt[k], cos_tilt[k]
        # Rz(theta_k) Rx(alpha_k) [0, 0, -f]: thrust up the tilted rotor axis
        fx, fy, fz = -_SIN[k] * sa * f, _COS[k] * sa * f, -ca * f
        rx, ry = l * _COS[k], l * _SIN[k]
        Fx += fx
        Fy += fy
        Fz += fz
        # r x F (rz = 0) plus the drag moment sigma_k c_d F (eq. 11)
        Mx += ry * fz + _SPIN[k] * cd * fx
        My += -rx * fz + _SPIN[k] * cd * fy
        Mz += rx * fy - ry * fx + _SPIN[k] * cd * fz
    return (Fx, Fy, Fz), (Mx, My, Mz)


@jit
def derivative(v, q, w, force_frd, moment_frd, dist_force_ned, dist_moment_frd, mass, J, gravity):
    """(p_dot, v_dot, q_dot, omega_dot) of eqs. (4), (5), (8); J is the diagonal inertia (3-tuple)."""
    Fw = m3.rotate(q, force_frd)
    vdot = ((Fw[0] + dist_force_ned[0]) / mass,
            (Fw[1] + dist_force_ned[1]) / mass,
            gravity + (Fw[2] + dist_force_ned[2]) / mass)
    Jw = (J[0] * w[0], J[1] * w[1], J[2] * w[2])
    gyro = m3.cross(w, Jw)  # the Coriolis term omega x J omega
    wdot = ((moment_frd[0] + dist_moment_frd[0] - gyro[0]) / J[0],
            (moment_frd[1] + dist_moment_frd[1] - gyro[1]) / J[1],
            (moment_frd[2] + dist_moment_frd[2] - gyro[2]) / J[2])
    return v, vdot, m3.qderiv(q, w), wdot


@jit
def _axpy(a, x, y):
    """y + a x for 3-tuples."""
    return (y[0] + a * x[0], y[1] + a * x[1], y[2] + a * x[2])


@jit
def _axpy4(a, x, y):
    """y + a x for 4-tuples (quaternions)."""
    return (y[0] + a * x[0], y[1] + a * x[1], y[2] + a * x[2], y[3] + a * x[3])


@jit
def rk4_step(p, v, q, w, force_frd, moment_frd, dist0, dist_half, dist1, mass, J, gravity, dt):
    """One classical RK4 step with the rotor wrench held and the disturbance sampled at t, t+dt/2, t+dt.
    ``dist*`` are (F_delta world, M_delta body) pairs. The quaternion is renormalised afterwards."""
    k1 = derivative(v, q, w, force_frd, moment_frd, dist0[0], dist0[1], mass, J, gravity)
    h = 0.5 * dt
    k2 = derivative(_axpy(h, k1[1], v), _axpy4(h, k1[2], q), _axpy(h, k1[3], w),
                    force_frd, moment_frd, dist_half[0], dist_half[1], mass, J, gravity)
    k3 = derivative(_axpy(h, k2[1], v), _axpy4(h, k2[2], q), _axpy(h, k2[3], w),
                    force_frd, moment_frd, dist_half[0], dist_half[1], mass, J, gravity)
    k4 = derivative(_axpy(dt, k3[1], v), _axpy4(dt, k3[2], q), _axpy(dt, k3[3], w),
                    force_frd, moment_frd, dist1[0], dist1[1], mass, J, gravity)
    s = dt / 6.0
    p = _axpy(s, k1[0], _axpy(2 * s, k2[0], _axpy(2 * s, k3[0], _axpy(s, k4[0], p))))
    v = _axpy(s, k1[1], _axpy(2 * s, k2[1], _axpy(2 * s, k3[1], _axpy(s, k4[1], v))))
    q = _axpy4(s, k1[2], _axpy4(2 * s, k2[2], _axpy4(2 * s, k3[2], _axpy4(s, k4[2], q))))
    w = _axpy(s, k1[3], _axpy(2 * s, k2[3], _axpy(2 * s, k3[3], _axpy(s, k4[3], w))))
    return p, v, m3.qnormalize(q), w


@jit
def ground_contact(p, v, w):
    """The ground at z = 0 (NED): a vehicle at or below it that is not climbing rests on it, held by
    friction (no sliding, no rotation, no bounce). Returns (p, v, w, on_ground)."""
    if p[2] >= 0.0 and v[2] >= 0.0:
        return (p[0], p[1], 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), True
    return p, v, w, False


@jit
def first_order(actual, command, dt, tau):
    """Exact discrete first-order lag of time constant tau (0: follows the command at once)."""
    if tau <= 0.0:
        return command
    return command + (actual - command) * math.exp(-dt / tau)


@jit
def wrap_pi(angle):
    """The angle in [-pi, pi) (rad)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@jit
def first_order_angle(actual, command, dt, tau):
    """``first_order`` for an angle that turns without end stops (a continuous tilt servo): the error
    decays along the shorter way round, so 170 deg -> -170 deg crosses 180 deg, not 0. Returns the
    angle in [-pi, pi)."""
    if tau <= 0.0:
        return command
    return wrap_pi(command - wrap_pi(command - actual) * math.exp(-dt / tau))


@jit
def rate_limited(before, after, max_step, wrap):
    """``after`` moved at most ``max_step`` (rad) from ``before``: a servo's slew-rate limit on top of its
    lag. With ``wrap`` (no end stops) the step is measured the shorter way round and the result is in
    [-pi, pi); without, across the plain difference (the servo cannot pass its end stops)."""
    step = wrap_pi(after - before) if wrap else after - before
    if step > max_step:
        step = max_step
    elif step < -max_step:
        step = -max_step
    return wrap_pi(before + step) if wrap else before + step

