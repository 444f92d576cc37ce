"""Compiled helpers for user controllers (control/user.py): the contract's arrays read as tuples, and the
setpoint's modes turned into tracking errors, so that each controller file holds its law and nothing else.
Each is a numba function a controller's ``control`` and ``observe`` may call (inlined by LLVM, math3d: why).
"""

from __future__ import annotations

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import (ATT_MODE_RATES, POS_MODE_ACCELERATION, POS_MODE_ALTITUDE, POS_MODE_VELOCITY,
                                  SETPOINT)
from tiltsitl.base.math3d import jit

# the state array's layout (control/user.py): position, velocity (world NED), attitude, body rate (FRD)
POS, VEL, QUAT, OMEGA = 0, 3, 6, 10
# the airframe array's (AIRFRAME_COLUMNS of base/params.py): mass, inertia diagonal, gravity
MASS, INERTIA, GRAVITY = 0, 1, 7
ZERO3 = (0.0, 0.0, 0.0)


@jit
def vec3(a, i):
    """a[i:i+3] as a tuple."""
    return (a[i], a[i + 1], a[i + 2])


@jit
def quat(a, i):
    """a[i:i+4] as a tuple (w, x, y, z)."""
    return (a[i], a[i + 1], a[i + 2], a[i + 3])


@jit
def put(a, i, v):
    """a[i:i+len(v)] = v (a tuple)."""
    for j in range(len(v)):
        a[i + j] = v[j]


@jit
def translation_errors(state, reference):
    """(p_ref - p, v_ref - v, a_ref), world NED, with the setpoint's position mode: velocity mode has no
    position error, acceleration mode neither nor a velocity error, altitude mode is acceleration mode
    horizontally and position mode vertically (base/layout.py)."""
    mode = int(reference[SETPOINT.pos_mode])
    e_p = m3.sub(vec3(reference, SETPOINT.pos_ned_m), vec3(state, POS))
    e_v = m3.sub(vec3(reference, SETPOINT.vel_ned_m_s), vec3(state, VEL))
    a_ref = vec3(reference, SETPOINT.acc_ned_m_s2)
    if mode == POS_MODE_VELOCITY:
        e_p = ZERO3
    elif mode == POS_MODE_ACCELERATION:
        e_p, e_v = ZERO3, ZERO3
    elif mode == POS_MODE_ALTITUDE:
        e_p, e_v = (0.0, 0.0, e_p[2]), (0.0, 0.0, e_v[2])
    return e_p, e_v, a_ref


@jit
def attitude_reference(state, reference):
    """(q_e = q_ref^-1 o q, the reference's body rate and its derivative, both in the reference frame). In
    the rates mode the reference attitude is the vehicle's own (q_e the identity: no attitude error)."""
    q = quat(state, QUAT)
    q_e = (1.0, 0.0, 0.0, 0.0)
    if int(reference[SETPOINT.att_mode]) != ATT_MODE_RATES:
        q_e = m3.qmul(m3.qconj(quat(reference, SETPOINT.quat)), q)
    return q_e, vec3(reference, SETPOINT.omega_frd_rad_s), vec3(reference, SETPOINT.omega_dot_rad_s2)


@jit
def gyroscopic(airframe, w):
    """omega x J omega (body FRD, N m) with the nominal diagonal inertia."""
    J = vec3(airframe, INERTIA)
    return m3.cross(w, (J[0] * w[0], J[1] * w[1], J[2] * w[2]))
