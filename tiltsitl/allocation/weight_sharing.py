"""Three rotors: the attitude at which the three that are left share the load.

With rotor k failed the map of eq. (33) loses two columns and becomes square (six inputs N_l, N_v of three
rotors, six wrench components), so a wanted wrench has exactly one answer, N = A_3^-1 [F; M]. Hovering
level (F = R^T (-m g e_3), M = 0) that answer gives the rotor opposite the failed one no force at all:
its tilt atan2(N_l, N_v) then follows the sign of whatever small force the loops ask of it, faster than a
lagging servo turns (docs/control.md, "Three rotors"). What loads it is the attitude.

The rotor forces are linear in the body force: f_j = |B_j F_frd| with B_j rotor j's two rows of the first
three columns of A_3^-1 (M = 0), so how the rotors share depends only on the direction of the force in
the body, b = F_frd / |F_frd|, not on its size. ``sharing_direction`` finds the direction in which the
three carry equal shares (f_a = f_b = f_c, two equations on the unit sphere), the one nearest straight
up (b = -e_3, the level hover): there the weakest rotor's share is a local maximum (with the equations
solved, moving b unloads one of the three), and it is the least tilted such attitude. (A second one,
about 60 deg from level, makes the three fight each other with 2.6 times the thrust.) For the paper's
airframe and rotor 1 failed it is roll 13.95, pitch 13.56 deg: 8.46 N on each rotor against 5.58 N each
on four (``tests/allocation/test_weight_sharing.py``).

``sharing_attitude`` turns the body so that b points along a wanted world force (the weight, or the
weight with the observer's disturbance estimate), keeping the heading as near a given yaw as the tilt
allows. Plain numpy and scipy, called by the flight logic (``sitl/flight/motor_failure.py``), never by
the compiled core.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.optimize import least_squares

from tiltsitl.allocation.effectiveness import allocation_matrix
from tiltsitl.base.airframe import ROTORS, Airframe
from tiltsitl.base.math3d import quat_from_euler, rotation_matrix

UP_FRD = np.array([0.0, 0.0, -1.0])   # the body direction the rotors push along in a level hover
UP_NED = np.array([0.0, 0.0, -1.0])   # the world direction of the force that carries the weight
SEARCH_TILT_RAD = math.radians(10.0)  # where the search for the equal share starts: 8 directions this far off up
SEARCH_STARTS = 8
SHARE_TOL = 1e-9                      # |f_a - f_b|, |f_b - f_c| per newton of force at a solution


def working(failed: int) -> np.ndarray:
    """(8,) the columns of A (N_l, N_v per rotor) of the rotors other than ``failed`` (1..4)."""
    if not 1 <= failed <= ROTORS:
        raise ValueError(f"failed rotor must be 1..{ROTORS}, got {failed}")
    keep = np.ones(2 * ROTORS, dtype=bool)
    keep[2 * (failed - 1): 2 * failed] = False
    return keep


def inverse_map(af: Airframe, failed: int) -> np.ndarray:
    """(6, 6) A_3^-1: the (N_l, N_v) of the three rotors left (in rotor order) per body wrench [F; M] (FRD)."""
    return np.linalg.inv(allocation_matrix(af)[:, working(failed)])


def rotor_thrusts(inv: np.ndarray, force_frd, moment_frd=(0.0, 0.0, 0.0)) -> np.ndarray:
    """(3,) thrust f_j = |N_j| (N) of the three rotors making the body wrench (force N, moment N m)."""
    N = inv @ np.concatenate([np.asarray(force_frd, dtype=float), np.asarray(moment_frd, dtype=float)])
    return np.hypot(N[0::2], N[1::2])


def direction_of(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """The body direction of the upward force at this roll and pitch: R^T (-e_3) (yaw plays no part)."""
    return rotation_matrix(quat_from_euler(roll_rad, pitch_rad, 0.0)).T @ UP_FRD


def tilt_of(direction_frd) -> tuple[float, float]:
    """(roll, pitch) rad at which ``direction_of`` is this unit body direction: R^T (-e_3) =
    (sin th, -sin ph cos th, -cos ph cos th)."""
    d = np.asarray(direction_frd, dtype=float)
    return math.atan2(-d[1], -d[2]), math.asin(max(-1.0, min(1.0, float(d[0]))))


def equal_share(inv: np.ndarray, force_n: float, moment_frd, start: tuple[float, float]) -> tuple[float, float] | None:
    """(roll, pitch) rad near ``start`` at which a body force of ``force_n`` newtons along ``direction_of`` and
    the moment ``moment_frd`` (N m) load the three rotors equally; None when the search does not converge."""
    def spread(x):
        f = rotor_thrusts(inv, force_n * direction_of(x[0], x[1]), moment_frd)
        return [(f[0] - f[1]) / force_n, (f[1] - f[2]) / force_n]

    sol = least_squares(spread, list(start), xtol=1e-15, ftol=1e-15, gtol=1e-15)
    if max(abs(r) for r in sol.fun) > SHARE_TOL:
        return None
    return float(sol.x[0]), float(sol.x[1])


def nearest_equal_share(inv: np.ndarray, force_n: float, moment_frd=(0.0, 0.0, 0.0)) -> tuple[float, float]:
    """The ``equal_share`` tilt nearest level, searched from SEARCH_STARTS directions SEARCH_TILT_RAD off
    level; raises ValueError when none converges."""
    best = None
    for k in range(SEARCH_STARTS):
        a = 2.0 * math.pi * k / SEARCH_STARTS
        x = equal_share(inv, force_n, moment_frd, (SEARCH_TILT_RAD * math.sin(a), SEARCH_TILT_RAD * math.cos(a)))
        if x is None:
            continue
        tilt = math.acos(min(1.0, -float(direction_of(*x)[2])))
        if best is None or tilt < best[0] - 1e-9:
            best = (tilt, x)
    if best is None:
        raise ValueError(f"no attitude shares a force of {force_n:g} N and the moment {tuple(moment_frd)} N m "
                         f"equally among the three rotors left")
    return best[1]


@functools.lru_cache(maxsize=32)
def sharing_tilt(af: Airframe, failed: int) -> tuple[float, float]:
    """(roll, pitch) rad of the equal-share hover nearest level with rotor ``failed`` out (module docstring)."""
    return nearest_equal_share(inverse_map(af, failed), af.mass_kg * af.gravity_m_s2)


def sharing_direction(af: Airframe, failed: int) -> np.ndarray:
    """(3,) unit body direction (FRD) of the force at which the three rotors left carry equal shares."""
    return direction_of(*sharing_tilt(af, failed))


def sharing_attitude(direction_frd, force_ned, yaw_rad: float) -> tuple[float, float, float, float]:
    """The attitude (quaternion, body to NED) at which the body direction ``direction_frd`` points along the
    world force ``force_ned``, heading as near ``yaw_rad`` as that allows: the hover attitude R_0 = R_z(yaw)
    R(roll, pitch) that maps the direction onto -e_3, turned by the least rotation taking -e_3 onto the force."""
    roll, pitch = tilt_of(direction_frd)
    R0 = rotation_matrix(quat_from_euler(roll, pitch, yaw_rad))
    f = np.asarray(force_ned, dtype=float)
    n = float(np.linalg.norm(f))
    R = least_rotation(UP_NED, f / n) @ R0 if n > 0.0 else R0
    return quat_of(R)


def least_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation matrix of least angle taking unit vector ``a`` onto unit vector ``b`` (Rodrigues)."""
    v = np.cross(a, b)
    c = float(a @ b)
    if c < -1.0 + 1e-12:   # opposite: half a turn about any axis normal to a
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
    return np.eye(3) + vx + vx @ vx / (1.0 + c)


def quat_of(R: np.ndarray) -> tuple[float, float, float, float]:
    """The unit quaternion [w, x, y, z] (w >= 0) of a rotation matrix (Shepperd's method)."""
    t = float(np.trace(R))
    if t > 0.0:
        s = 2.0 * math.sqrt(1.0 + t)
        q = (0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 0.0))
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (R[j, i] + R[i, j]) / s
        v[k] = (R[k, i] + R[i, k]) / s
        q = ((R[k, j] - R[j, k]) / s, v[0], v[1], v[2])
    if q[0] < 0.0:
        q = tuple(-c for c in q)
    return tuple(float(c) for c in q)
