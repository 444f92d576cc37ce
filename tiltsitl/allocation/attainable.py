"""The attainable wrench set: every force and moment the rotors can make within their limits.

Rotor k makes N_k = (N_l,k, N_v,k) = f_k (sin alpha_k, cos alpha_k) (eqs. 30-31) with the thrust
f_k = k_f n_k^2 <= f_max = k_f n_max^2 (eq. 36) and the tilt alpha_k in [tilt_min, tilt_max]; the body
wrench is linear in N, [F; M] = A N (eq. 33, ``effectiveness.allocation_matrix``). So the set of body
wrenches is W = A (S_1 x S_2 x S_3 x S_4), the image of the four rotor sets S_k under one matrix: a
convex body in R^6 when each S_k is convex (the disc of a continuous tilt, as the paper's airframe
has, or a sector of at most 180 degrees). For a wider sector, or a lower motor limit above zero (an
annulus), S_k is not convex and this module works with its convex hull with the origin (a necessary
condition then: what is outside the hull is outside the set); the constrained allocation
(``constrained.py``) makes the same relaxation and clips those limits afterwards. A failed motor's
S_k is {0}.

Membership is a linear program: S_k is approximated by polygons from inside (vertices on the arc) and
from outside (edges tangent to the arc), with m vertices the two differ by a factor cos(pi / m)
(1.2e-4 at the default m = 200), and ``gauge`` returns the largest lambda for which base + lambda dir
lies in each (scipy's HiGHS). For dir = w, base = 0 that is the scale of w the rotors can make:
lambda >= 1 fits, lambda < 1 falls short by (1 - lambda) w. Forces are taken in the world frame (NED)
at an attitude q, moments in the body frame (FRD), as the controller asks for them (eqs. 17, 25).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linprog

from tiltsitl.allocation.effectiveness import allocation_matrix
from tiltsitl.allocation.linear import pseudo_inverses
from tiltsitl.base.airframe import ROTORS, Airframe
from tiltsitl.base.math3d import rotation_matrix

VERTICES = 200        # polygon vertices of a full disc (fewer for a sector, in proportion)
GAUGE_CAP = 1e6       # the largest scale reported: a zero wrench (or a direction the set never ends in)
FULL_CIRCLE = 2.0 * math.pi - 1e-9


@dataclass(frozen=True)
class RotorSets:
    """The vertices (4, m, 2) of each rotor's (N_l, N_v) polygon, from inside and from outside, and the
    6x8 matrix A they map through. ``failed`` rotors have no vertices (their polygons are {0})."""

    A: np.ndarray
    inner: np.ndarray
    outer: np.ndarray
    working: tuple[bool, ...]
    f_max_n: float
    exact_convex: bool     # every rotor set is convex (disc or sector <= 180 deg, lower motor limit 0)


def rotor_sets(af: Airframe, failed: int = 0, vertices: int = VERTICES) -> RotorSets:
    """The polygons of ``af``'s rotors within motor and tilt limits; ``failed`` 1..4 (0 none) makes nothing."""
    f_max = af.kf_n_s2 * af.motor_max_rad_s ** 2
    span = af.tilt_max_rad - af.tilt_min_rad
    if span >= FULL_CIRCLE:
        m = vertices
        a = 2.0 * math.pi * np.arange(m) / m          # a vertex at tilt 0: the upward (0, f_max) itself
        step = 2.0 * math.pi / m
        inner = np.stack([np.sin(a), np.cos(a)], axis=1) * f_max
        mid = a + step / 2.0
        outer = np.stack([np.sin(mid), np.cos(mid)], axis=1) * (f_max / math.cos(step / 2.0))
    else:   # a sector from the origin (the motor may stop): the arc's points, its tangents, and the origin
        m = max(8, int(math.ceil(vertices * span / (2.0 * math.pi))))
        a = af.tilt_min_rad + span * np.arange(m + 1) / m
        step = span / m
        arc = np.stack([np.sin(a), np.cos(a)], axis=1) * f_max
        mid = a[:-1] + step / 2.0
        tangent = np.stack([np.sin(mid), np.cos(mid)], axis=1) * (f_max / math.cos(step / 2.0))
        origin = np.zeros((1, 2))
        inner = np.concatenate([origin, arc])
        outer = np.concatenate([origin, arc[:1], tangent, arc[-1:]])
    working = tuple(k + 1 != failed for k in range(ROTORS))
    convex = (span >= FULL_CIRCLE or span <= math.pi + 1e-12) and af.motor_min_rad_s == 0.0
    return RotorSets(allocation_matrix(af), np.tile(inner, (ROTORS, 1, 1)), np.tile(outer, (ROTORS, 1, 1)),
                     working, f_max, convex)


def _columns(sets: RotorSets, vertices: np.ndarray) -> np.ndarray:
    """(6, V): the body wrench of every working rotor's every vertex (one LP variable each)."""
    cols = []
    for k in range(ROTORS):
        if sets.working[k]:
            cols.append(sets.A[:, 2 * k: 2 * k + 2] @ vertices[k].T)
    return np.concatenate(cols, axis=1) if cols else np.zeros((6, 0))


def _gauge(sets: RotorSets, vertices: np.ndarray, base: np.ndarray, direction: np.ndarray) -> float:
    """max lambda with base + lambda direction = sum_k sum_j mu_kj A_k v_kj, mu >= 0, sum_j mu_kj <= 1
    (a convex combination of rotor k's vertices and the origin); -inf when even lambda = 0 is out."""
    cols = _columns(sets, vertices)
    n = cols.shape[1]
    per = [len(vertices[k]) for k in range(ROTORS) if sets.working[k]]
    a_eq = np.hstack([cols, -direction[:, None]])
    a_ub = np.zeros((len(per), n + 1))
    start = 0
    for i, count in enumerate(per):
        a_ub[i, start:start + count] = 1.0
        start += count
    c = np.zeros(n + 1)
    c[-1] = -1.0
    bounds = [(0.0, None)] * n + [(-GAUGE_CAP, GAUGE_CAP)]
    res = linprog(c, A_ub=a_ub, b_ub=np.ones(len(per)), A_eq=a_eq, b_eq=base, bounds=bounds, method="highs")
    if res.status == 2:    # infeasible: base itself is outside
        return -math.inf
    if res.status != 0:
        raise RuntimeError(f"attainable: the linear program failed ({res.message})")
    return float(res.x[-1])


@dataclass(frozen=True)
class Fit:
    """How much of a wanted wrench the rotors can make: lambda between ``scale_inner`` (certainly made)
    and ``scale_outer`` (at most). ``shortfall_*`` is what is missing, (1 - lambda) of the wanted force
    (N) and moment (N m) along the wanted wrench, 0 when it fits (lambda from inside: conservative)."""

    scale_inner: float
    scale_outer: float
    shortfall_force_n: float
    shortfall_moment_nm: float

    @property
    def fits(self) -> bool:
        """The wrench is certainly attainable (the inside polygon holds it)."""
        return self.scale_inner >= 1.0

    @property
    def outside(self) -> bool:
        """The wrench is certainly not attainable (even the outside polygon misses it)."""
        return self.scale_outer < 1.0


def body_wrench(force_ned_n, moment_frd_nm, quat) -> np.ndarray:
    """[F_frd; M_frd] (6,) of a force in the world frame at attitude ``quat`` and a body moment."""
    return np.concatenate([rotation_matrix(np.asarray(quat, float)).T @ np.asarray(force_ned_n, float),
                           np.asarray(moment_frd_nm, float)])


def fit(sets: RotorSets, force_ned_n, moment_frd_nm, quat=(1.0, 0.0, 0.0, 0.0)) -> Fit:
    """Does the wrench (force world NED, moment body FRD, at attitude ``quat``) fit, and by how much not."""
    w = body_wrench(force_ned_n, moment_frd_nm, quat)
    zero = np.zeros(6)
    lo = _gauge(sets, sets.inner, zero, w)
    hi = _gauge(sets, sets.outer, zero, w)
    short = max(0.0, 1.0 - lo)
    return Fit(lo, hi, short * float(np.linalg.norm(w[:3])), short * float(np.linalg.norm(w[3:])))


def pseudo_inverse_fits(af: Airframe, wrenches_frd: np.ndarray, failed: int = 0) -> np.ndarray:
    """(S,) bool: the minimum-norm rotor forces N = A^+ w (eq. 35) of each body wrench (S, 6) are within
    every working rotor's disc (and tilt range): a cheap sufficient test (True: certainly attainable)."""
    N = np.asarray(wrenches_frd, float) @ pseudo_inverses(af)[failed].T
    Nl, Nv = N[:, 0::2], N[:, 1::2]
    f = np.hypot(Nl, Nv)
    tilt = np.arctan2(Nl, Nv)
    ok = (f <= af.kf_n_s2 * af.motor_max_rad_s ** 2) & (f >= af.kf_n_s2 * af.motor_min_rad_s ** 2)
    if af.tilt_max_rad - af.tilt_min_rad < FULL_CIRCLE:
        ok &= (tilt >= af.tilt_min_rad) & (tilt <= af.tilt_max_rad) | (f == 0.0)
    if failed:
        ok[:, failed - 1] = True
    return ok.all(axis=1)


def force_slice(sets: RotorSets, quat, moment_frd_nm, centre_ned_n, axes: tuple[int, int],
                directions: int = 72) -> tuple[np.ndarray, np.ndarray]:
    """The boundary of a plane slice of the world-force set at attitude ``quat`` with the body moment held at
    ``moment_frd_nm``: the plane through ``centre_ned_n`` spanned by world axes ``axes`` (0 N, 1 E, 2 D).
    Returns (inner, outer) boundary points (directions, 3): the furthest force along each ray from the
    centre; the centre itself must be attainable (else a ValueError)."""
    R = rotation_matrix(np.asarray(quat, float))
    base = np.concatenate([R.T @ np.asarray(centre_ned_n, float), np.asarray(moment_frd_nm, float)])
    out = []
    for vertices in (sets.inner, sets.outer):
        pts = np.empty((directions, 3))
        for i, ang in enumerate(2.0 * math.pi * np.arange(directions) / directions):
            u = np.zeros(3)
            u[axes[0]], u[axes[1]] = math.cos(ang), math.sin(ang)
            lam = _gauge(sets, vertices, base, np.concatenate([R.T @ u, np.zeros(3)]))
            if lam == -math.inf:
                raise ValueError("force_slice: the centre of the slice is not attainable")
            pts[i] = np.asarray(centre_ned_n, float) + lam * u
        out.append(pts)
    return out[0], out[1]
