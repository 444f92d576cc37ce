"""Vectors and quaternions as tuples, compiled with numba so the core can inline them.

Conventions (docs/frames.md): quaternions scalar first ``(w, x, y, z)``, Hamilton
product, ``R(q)`` maps body FRD to world NED (eq. 3). All functions are pure and work
from plain Python too (numba compiles them on first call).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# The decorator of the core's arithmetic (here, plant/, control/, allocation/). forceinline=True: numba
# compiles each function on its own, once per argument types, and marks it alwaysinline, so that LLVM
# inlines it into every caller (LLVM's own cost model leaves many of them as calls across compiled
# functions: the single-vehicle rate falls by a seventh). Not inline="always", which inlines in numba's IR:
# the same machine code, but numba then types and transforms the whole step as one huge function, which made
# a fresh install's first run three times longer (tiltsitl/core.py, ``stage``).
# NumPy's error model: a division by zero gives inf or NaN, as in the kernel these are inlined into (a
# function compiled on its own would otherwise keep the error model of its first caller).
# No fastmath: the arithmetic stays in the written order, so results do not depend on the inlining.
jit = nb.njit(cache=True, fastmath=False, nogil=True, forceinline=True, error_model="numpy")


@jit
def add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


@jit
def sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@jit
def scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


@jit
def dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@jit
def cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@jit
def norm(a):
    return math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


@jit
def qmul(a, b):
    """Hamilton product a o b."""
    return (
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )


@jit
def qconj(q):
    """Inverse of a unit quaternion."""
    return (q[0], -q[1], -q[2], -q[3])


@jit
def qnormalize(q):
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@jit
def qvec(v):
    """A 3-vector as a pure quaternion (0, v)."""
    return (0.0, v[0], v[1], v[2])


@jit
def rotate(q, v):
    """R(q) v: a body vector expressed in the world frame (eq. 3)."""
    w, x, y, z = q
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z): the expanded Euler-Rodrigues formula
    tx = 2.0 * (y * v[2] - z * v[1])
    ty = 2.0 * (z * v[0] - x * v[2])
    tz = 2.0 * (x * v[1] - y * v[0])
    return (
        v[0] + w * tx + (y * tz - z * ty),
        v[1] + w * ty + (z * tx - x * tz),
        v[2] + w * tz + (x * ty - y * tx),
    )


@jit
def rotate_inv(q, v):
    """R(q)^T v: a world vector expressed in the body frame."""
    return rotate(qconj(q), v)


@jit
def qderiv(q, omega):
    """Quaternion kinematics q_dot = 1/2 q o (0, omega), omega in the body frame (eq. 4)."""
    p = qmul(q, qvec(omega))
    return (0.5 * p[0], 0.5 * p[1], 0.5 * p[2], 0.5 * p[3])


@jit
def qexp(rv):
    """The unit quaternion of the rotation vector ``rv`` (axis times angle, rad)."""
    angle = norm(rv)
    if angle < 1e-12:  # sin(a/2)/a -> 1/2: the first-order quaternion, exact to rounding
        return qnormalize((1.0, 0.5 * rv[0], 0.5 * rv[1], 0.5 * rv[2]))
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), s * rv[0], s * rv[1], s * rv[2])


@jit
def qlog(q):
    """The rotation vector (axis times angle in [0, pi], rad) of the unit quaternion ``q`` (either sign)."""
    sign = 1.0 if q[0] >= 0.0 else -1.0
    v = (sign * q[1], sign * q[2], sign * q[3])
    n = norm(v)
    if n < 1e-300:
        return (0.0, 0.0, 0.0)
    return scale(2.0 * math.atan2(n, sign * q[0]) / n, v)


def rotation_matrix(q) -> np.ndarray:
    """R(q) as a 3x3 array, by eq. (3) written out (independent of ``rotate``; used by tests)."""
    q0, qv = q[0], np.asarray(q[1:], dtype=float)
    S = np.array([[0, -qv[2], qv[1]], [qv[2], 0, -qv[0]], [-qv[1], qv[0], 0]])
    return (q0 * q0 - qv @ qv) * np.eye(3) + 2 * np.outer(qv, qv) + 2 * q0 * S


def quat_from_euler(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """ZYX (yaw, pitch, roll) Euler angles -> unit quaternion (body to world)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quat(q) -> np.ndarray:
    """Unit quaternion(s) (..., 4) -> ZYX Euler angles (..., 3) = roll, pitch, yaw in radians."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def attitude_error_quat(q, q_d) -> np.ndarray:
    """q_e = q^-1 o q_d (eq. 22) for arrays (..., 4), q^-1 = (w, -v) (q of any norm: scaled by |q|^2)."""
    q, q_d = np.asarray(q, dtype=float), np.asarray(q_d, dtype=float)
    w, v = q[..., :1], q[..., 1:]
    w_d, v_d = q_d[..., :1], q_d[..., 1:]
    # scalar w w_d + v . v_d, vector w v_d - w_d v - v x v_d
    # the dot product written out, so that one flight and a batch of them round alike (tiltsitl.sweep.inflight)
    dot = v[..., :1] * v_d[..., :1] + v[..., 1:2] * v_d[..., 1:2] + v[..., 2:] * v_d[..., 2:]
    return np.concatenate([w * w_d + dot,
                           w * v_d - w_d * v - np.cross(v, v_d)], axis=-1)


def attitude_error_rad(q, q_d) -> np.ndarray:
    """Geodesic angle between attitudes, 2 atan2(|q_v,e|, |q_0,e|) of q_e = q^-1 o q_d; arrays (..., 4).

    atan2 rather than 2 acos|q_0,e|: near zero acos loses half the digits (a 1e-8 rad error reads as
    1e-4 rad in float64, and float32 telemetry floors at ~0.03 deg), atan2 keeps full relative precision.
    Quaternions need not be unit: atan2 of the two parts is scale-free."""
    q_e = attitude_error_quat(q, q_d)
    return 2.0 * np.arctan2(np.linalg.norm(q_e[..., 1:], axis=-1), np.abs(q_e[..., 0]))
