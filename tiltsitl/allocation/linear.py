"""Linear control allocation (eqs. 35-37, with the dimensional fix of eq. 36) and saturation.

The pseudo-inverse of the constant matrix A is computed once per airframe (and once more per
failed motor, with that rotor's columns removed) and handed to the compiled core, which
turns a requested body wrench into tilt angles and motor speeds, clips them to the airframe's
limits, and reports the wrench that clipping lost instead of hiding it.
"""

from __future__ import annotations

import math

import numpy as np

from tiltsitl.allocation.effectiveness import allocation_matrix
from tiltsitl.base.airframe import Airframe
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)


def pseudo_inverses(af: Airframe) -> np.ndarray:
    """(5, 8, 6): A^+ with all four rotors (index 0) and with rotor k failed (index k = 1..4)."""
    A = allocation_matrix(af)
    out = np.empty((5, 8, 6))
    out[0] = np.linalg.pinv(A)
    for k in range(1, 5):
        keep = np.ones(8, dtype=bool)
        keep[2 * (k - 1): 2 * k] = False
        P = np.zeros((8, 6))
        P[keep] = np.linalg.pinv(A[:, keep])
        out[k] = P
    return out


@jit
def split(N_l, N_v, kf):
    """One rotor's (N_l, N_v) -> (motor speed rad/s, tilt rad): eq. (37) and eq. (36) corrected,
    n = sqrt(sqrt(N_l^2 + N_v^2) / k_f)."""
    return speed(N_l, N_v, kf), math.atan2(N_l, N_v)


@jit
def speed(N_l, N_v, kf):
    """The motor speed of ``split`` alone (rad/s)."""
    return math.sqrt(math.sqrt(N_l * N_l + N_v * N_v) / kf)


@jit
def allocate(pinv, wrench, kf, n_min, n_max, tilt_min, tilt_max, failed, n_cmd, tilt_cmd):
    """Fill n_cmd, tilt_cmd (4,) for the body wrench (6,) via N = A^+ w (eq. 35), clipped to the
    limits; a failed motor (1..4, 0 none) gets n = 0. Returns True when anything was clipped."""
    saturated = False
    for k in range(4):
        n, a, _, _, clipped, _ = rotor_command(pinv[2 * k], pinv[2 * k + 1], wrench, (kf, n_min, n_max, tilt_min, tilt_max),
                                            failed == k + 1, True)
        n_cmd[k] = n
        tilt_cmd[k] = a
        saturated = saturated or clipped
    return saturated


@jit
def clip(n, a, limits, failed):
    """One rotor's motor speed and tilt clipped to ``limits`` = (k_f, n_min, n_max, tilt_min, tilt_max),
    each on its own; a ``failed`` rotor gets n = 0, tilt 0. Returns (n, tilt, clipped, whether the tilt
    is still atan2(N_l, N_v))."""
    _, n_min, n_max, tilt_min, tilt_max = limits
    clipped = False
    exact = True
    if failed:
        n, a, exact = 0.0, 0.0, False
    elif n > n_max:
        n, clipped = n_max, True
    elif n < n_min:
        n, clipped = n_min, True
    if a > tilt_max:
        a, clipped, exact = tilt_max, True, False
    elif a < tilt_min:
        a, clipped, exact = tilt_min, True, False
    return n, a, clipped, exact


@jit
def rotor_commands(N, kf, n_min, n_max, tilt_min, tilt_max, failed, n_cmd, tilt_cmd):
    """Fill n_cmd, tilt_cmd (4,) from N = [N_l1, N_v1, ...] (8,) per rotor (eqs. 36-37), each clipped
    to the limits on its own (``clip``); a failed motor (1..4, 0 none) gets n = 0. Returns True when
    anything was clipped. The constrained allocation's last step."""
    saturated = False
    limits = (kf, n_min, n_max, tilt_min, tilt_max)
    for k in range(4):
        n, a = split(N[2 * k], N[2 * k + 1], kf)
        n, a, clipped, _ = clip(n, a, limits, failed == k + 1)
        n_cmd[k] = n
        tilt_cmd[k] = a
        saturated = saturated or clipped
    return saturated


@jit
def _dot6(a, b):
    """sum a_j b_j, j = 0..5, added in that order."""
    return ((((((0.0 + a[0] * b[0]) + a[1] * b[1]) + a[2] * b[2]) + a[3] * b[3]) + a[4] * b[4]) + a[5] * b[5])


@jit
def rotor_command(lateral_row, vertical_row, wrench, limits, failed, angle):
    """One rotor's share of the wrench (6 body components): N_l, N_v = its two rows of A^+ times the
    wrench (eq. 35), split by eqs. (36)-(37) and clipped to ``limits`` = (k_f, n_min, n_max, tilt_min,
    tilt_max); a ``failed`` rotor gets n = 0. Returns (n rad/s, tilt rad, sin tilt, cos tilt, clipped,
    (N_l, N_v)).
    An unclipped tilt is atan2(N_l, N_v), so its sine and cosine are N_l / T and N_v / T with
    T = sqrt(N_l^2 + N_v^2) (eqs. 30-31): the rotor wrench then needs no sin or cos (equal to
    sin(tilt), cos(tilt) within a few units in the last place). Without ``angle`` the tilt is left
    out (NaN; no atan2) for a caller that knows the limits cannot clip it and takes atan2(N_l, N_v)
    itself when it needs the angle."""
    kf = limits[0]
    N_l = _dot6(lateral_row, wrench)
    N_v = _dot6(vertical_row, wrench)
    if angle:
        n, a = split(N_l, N_v, kf)
    else:
        n, a = speed(N_l, N_v, kf), math.nan
    n, a, clipped, exact = clip(n, a, limits, failed)
    T = math.sqrt(N_l * N_l + N_v * N_v)
    if exact and T > 0.0:
        return n, a, N_l / T, N_v / T, clipped, (N_l, N_v)
    return n, a, math.sin(a), math.cos(a), clipped, (N_l, N_v)
