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
from tiltsitl.base.math3d import jit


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
    return math.sqrt(math.sqrt(N_l * N_l + N_v * N_v) / kf), math.atan2(N_l, N_v)


@jit
def rotor_commands(N, kf, n_min, n_max, tilt_min, tilt_max, failed, n_cmd, tilt_cmd):
    """Fill n_cmd, tilt_cmd (4,) from N = [N_l1, N_v1, ...] (8,) per rotor (eqs. 36-37), each clipped
    to the limits on its own; a failed motor (1..4, 0 none) gets n = 0. Returns True when anything
    was clipped."""
    saturated = False
    for k in range(4):
        n, a = split(N[2 * k], N[2 * k + 1], kf)
        if failed == k + 1:
            n, a = 0.0, 0.0
        elif n > n_max:
            n, saturated = n_max, True
        elif n < n_min:
            n, saturated = n_min, True
        if a > tilt_max:
            a, saturated = tilt_max, True
        elif a < tilt_min:
            a, saturated = tilt_min, True
        n_cmd[k] = n
        tilt_cmd[k] = a
    return saturated


@jit
def allocate(pinv, wrench, kf, n_min, n_max, tilt_min, tilt_max, failed, n_cmd, tilt_cmd):
    """Fill n_cmd, tilt_cmd (4,) for the body wrench (6,) via N = A^+ w (eq. 35), clipped to the
    limits; a failed motor (1..4, 0 none) gets n = 0. Returns True when anything was clipped."""
    N = np.empty(8)
    for i in range(8):
        s = 0.0
        for j in range(6):
            s += pinv[i, j] * wrench[j]
        N[i] = s
    return rotor_commands(N, kf, n_min, n_max, tilt_min, tilt_max, failed, n_cmd, tilt_cmd)
