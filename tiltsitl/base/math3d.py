"""Vectors and quaternions as tuples, compiled with numba so the core can inline them.

Conventions (DESIGN.md section 1): quaternions scalar first ``(w, x, y, z)``, Hamilton
product, ``R(q)`` maps body FRD to world NED (eq. 3). All functions are pure and work
from plain Python too (numba compiles them on first call).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

# inline="always": numba inlines these small functions into their callers (the core's step), which LLVM
# does not do on its own across compiled functions; the single-vehicle rate rises by about a fifth.
# No fastmath: the arithmetic stays in the written order, so results do not depend on the inlining.
jit = nb.njit(cache=True, fastmath=False, nogil=True, inline="always")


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


def attitude_error_rad(q, q_d) -> np.ndarray:
    """Geodesic angle between attitudes, 2 acos(|w_e|) of q^-1 o q_d (DESIGN.md section 1); arrays (..., 4)."""
    q, q_d = np.asarray(q, dtype=float), np.asarray(q_d, dtype=float)
    w_e = np.abs(np.sum(q * q_d, axis=-1))  # scalar part of q^-1 o q_d for unit quaternions
    return 2.0 * np.arccos(np.clip(w_e, 0.0, 1.0))
