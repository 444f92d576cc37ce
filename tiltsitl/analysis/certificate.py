"""The stability certificate: the bounds of the paper's Theorems 1-4 for one run, against what it did.

From the gains (the parameter registry with the run's values), the observer gains beta1, beta2 and a
bound on the rate of the disturbance (given, or measured from the run), ``certify`` computes each
bound of the closed-loop analysis (eqs. 38-53) and the value the flight reached over the evaluation
window; ``holds`` says whether the measured value stayed inside. docs/certificate.md derives every
constant and says which assumption each bound needs.

The Lyapunov arguments of Theorems 1 and 2 show that V = e^T P e decreases outside a ball of radius r
(the radius the paper prints); the trajectory then ends in the smallest level set of V holding that
ball, whose radius is r sqrt(lambda_max(P) / lambda_min(P)). That rigorous radius is ``bound``; the
printed one is kept as ``constants.paper_bound``. Theorems 3 and 4 use V = q_0e^2 and V = |p_e|^2,
whose level sets are the regions themselves: their bounds are exact as printed.

Signs: with q_e = q^-1 o q_d the stable attitude law is omega_d = +k_q sign(q_0e) q_ve (the paper's
eq. (23) and its proof (49)-(51) print a minus); the inner-loop error enters the closed loop (44)
with the opposite sign from (45) with this convention, which changes no eigenvalue of P_cl
(the similarity diag(-I, I, I) maps one onto the other).

Everything here is pure: arrays in, numbers out. ``Bound.as_dict`` is what ``metrics.json`` holds.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy import linalg

from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import params as params_mod
from tiltsitl.base.airframe import Airframe
from tiltsitl.base.math3d import attitude_error_quat, attitude_error_rad, rotation_matrix
from tiltsitl.base.params import CTL_PID

HOLDS_RTOL = 1e-6    # measured <= bound (1 + HOLDS_RTOL) + resolution: a bound met with equality (a step from rest) holds
HOLDS_ATOL = 1e-12
# what a float32 telemetry field resolves (a quaternion component to ~6e-8, a position of 10 m to ~1e-6 m),
# with a margin: differences below these are the log's rounding, not the vehicle
RESOLUTION = {"deg": 1e-4, "m": 1e-5}
STEP_RATIO = 3.0     # a reference change this many times its neighbours' is a step (see reference_steps)
STEP_FLOOR = 1e-9    # m or rad: smaller changes are round-off, never steps


# --- the linear algebra of Theorems 1 and 2 ------------------------------------------------------------

def observer_matrix(beta1: float, beta2: float) -> np.ndarray:
    """A - LC of the observer error dynamics (39)-(40) for one axis, state [e_1, e_2]."""
    return np.array([[-beta1, 1.0], [-beta2, 0.0]])


def closed_loop_matrix(kp: float, kd: float, beta1: float, beta2: float) -> np.ndarray:
    """A_cl of eq. (45) for one axis, state [v_e (or omega_e), e_1, e_2]: the reduced dynamics
    (1 + k_d) e_dot = -k_p e + e_2 + d_dot (eqs. 16, 21 with the ESO's residual e_2) beside (39)."""
    c = 1.0 / (1.0 + kd)
    return np.block([[np.array([[-c * kp, 0.0, c]])], [np.zeros((2, 1)), observer_matrix(beta1, beta2)]])


def lyapunov(a: np.ndarray) -> np.ndarray | None:
    """P with a^T P + P a = -I, or None when a is not Hurwitz (no such positive definite P)."""
    if np.max(np.linalg.eigvals(a).real) >= 0.0:
        return None
    p = linalg.solve_continuous_lyapunov(a.T, -np.eye(len(a)))
    return 0.5 * (p + p.T)


@dataclass(frozen=True)
class Radius:
    """A Lyapunov ball: the paper's radius r and the ultimate bound r sqrt(lambda_max / lambda_min)."""

    paper: float
    rigorous: float
    lambda_max: float
    lambda_min: float


def _radius(ps: list[np.ndarray | None], drive: float) -> Radius | None:
    """The ball 2 drive lambda_max(P) over block-diagonal P = diag(ps); None when a block is unstable."""
    if any(p is None for p in ps):
        return None
    eig = np.concatenate([np.linalg.eigvalsh(p) for p in ps])
    lmax, lmin = float(eig.max()), float(eig.min())
    r = 2.0 * drive * lmax
    return Radius(r, r * math.sqrt(lmax / lmin), lmax, lmin)


def observer_radius(beta1: float, beta2: float, h_max: float) -> Radius | None:
    """Theorem 1: |e_o| <= 2 h_max lambda_max(P_o), (A - LC)^T P_o + P_o (A - LC) = -I. The three
    axes share one P (P_o = P kron I_3), so one axis gives lambda_max and lambda_min of all."""
    return _radius([lyapunov(observer_matrix(beta1, beta2))], h_max)


def inner_loop_radius(kp, kd, beta1: float, beta2: float, h_max: float, d_dot_max: float) -> Radius | None:
    """Theorem 2: |e_cl| <= 2 lambda_max(P_cl) (h_max + |B_2| d_dot_max), |B_2| = max 1 / (1 + k_d)
    (eq. 47). Per-axis gains kp, kd (3,): A_cl is block diagonal over the axes."""
    kp, kd = np.broadcast_to(kp, 3), np.broadcast_to(kd, 3)
    ps = [lyapunov(closed_loop_matrix(float(p), float(d), beta1, beta2)) for p, d in zip(kp, kd)]
    return _radius(ps, h_max + d_dot_max * float(np.max(1.0 / (1.0 + kd))))


def attitude_region(eps_omega: float, k_q: float, omega_ref_max: float = 0.0) -> float | None:
    """Theorem 3: |q_ve| <= (eps_omega + omega_ref_max) / k_q, as a geodesic angle (rad), when that
    ratio is below one (else None: the theorem's condition k_q > eps_omega fails). omega_ref_max is
    the reference's own rate, zero under Assumption 4; docs/certificate.md derives the term."""
    ratio = (eps_omega + omega_ref_max) / k_q if k_q > 0 else math.inf
    return 2.0 * math.asin(ratio) if ratio < 1.0 else None


def position_radius(eps_v: float, p_d_dot_max: float, k) -> float | None:
    """Theorem 4: |p_e| <= (eps_v + beta_p_d_dot) / k, k the smallest position gain (eq. 53)."""
    k_min = float(np.min(k))
    return (eps_v + p_d_dot_max) / k_min if k_min > 0 else None


# --- the tight bounds: the peak-to-peak gain of the discrete error dynamics -------------------------
#
# The observers are forward-Euler at the control period dt (control/inner.py, eso_step), so their errors obey
# linear recursions driven by the change of the disturbance from one control step to the next; an output is
# then bounded by the impulse response's weights times the sizes of those changes (the peak-to-peak gain).
# A log holds one sample every L control steps: the changes between two samples are taken as monotone along
# one direction (a ramp or a jump, not an oscillation faster than the log), so that their sizes add up to the
# change between the samples, which the log measures; each block of L steps then weighs with the largest
# |h_i| in it. docs/certificate.md derives the recursions and states what they assume.

L1_TOL = 1e-15       # impulse responses are summed until what is left is below this share of them
MAX_STEPS = 5_000_000
BLOCK_PAD = 2        # steps each block's weight looks beyond it: a change d_j+1 - d_j spans two steps


def discrete_observer(b1: float, b2: float, dt: float) -> np.ndarray:
    """Phi of the observer error [e_1, e_2]_k (one axis): e_k+1 = Phi e_k + [0, 1] (d_k+1 - d_k), with
    d_k the disturbance the plant applied over step k (eq. 19 integrated by forward Euler)."""
    return np.array([[1.0 - dt * b1, dt], [-dt * b2, 1.0]])


def discrete_inner_loop(kp: float, kd: float, b1: float, b2: float, dt: float) -> np.ndarray:
    """Phi of [v_e, e_1, e_2]_k (one axis) of the ESO-PD inner loop: v_e,k+1 = (1 - dt k_p / (1 + k_d)) v_e,k
    - dt e_2,k + u_k (eqs. 16, 20 with the previous step's estimate) beside ``discrete_observer``."""
    return np.block([[np.array([[1.0 - dt * kp / (1.0 + kd), 0.0, -dt]])],
                     [np.zeros((2, 1)), discrete_observer(b1, b2, dt)]])


def impulse_response(phi: np.ndarray, gamma, c) -> np.ndarray | None:
    """h_i = c Phi^i gamma, i = 0, 1, ... until the rest of sum |h_i| is below L1_TOL of it; None when Phi is
    not Schur stable (no bound). By eigendecomposition, checked against the recursion's first steps."""
    lam, vec = np.linalg.eig(phi)
    rho = float(np.max(np.abs(lam)))
    if rho >= 1.0:
        return None
    c, gamma = np.asarray(c, float), np.asarray(gamma, float)
    n = int(min(MAX_STEPS, math.ceil(math.log(L1_TOL * (1.0 - rho)) / math.log(rho)) + 2)) if rho > 0 else 2
    coef = (c @ vec) * np.linalg.solve(vec, gamma)
    h = np.real(np.power.outer(lam, np.arange(n)).T @ coef)
    x = gamma
    for i in range(min(n, 50)):   # the recursion itself: guards against an ill-conditioned eigenbasis
        if not math.isclose(float(c @ x), h[i], rel_tol=1e-6, abs_tol=1e-12):
            h = np.empty(n)
            x = gamma
            for j in range(n):
                h[j], x = float(c @ x), phi @ x
            return h
        x = phi @ x
    return h


def block_weights(h: np.ndarray, steps: int) -> np.ndarray:
    """w_b = max |h_i| over block b = [b L - pad, (b + 1) L + pad) of the impulse response (L = ``steps``,
    the control steps between two log samples): what a change between two samples b intervals back weighs."""
    a = np.abs(np.asarray(h, float))
    blocks = -(-len(a) // steps)
    return np.array([a[max(0, b * steps - BLOCK_PAD):(b + 1) * steps + BLOCK_PAD].max() for b in range(blocks)])


def _axes_response(responses: list[np.ndarray | None]) -> np.ndarray | None:
    """max over the axes of |h_i| (three per-axis responses on a vector input, by Minkowski's inequality);
    None when an axis is unstable."""
    if any(h is None for h in responses):
        return None
    n = max(len(h) for h in responses)
    return np.max([np.pad(np.abs(h), (0, n - len(h))) for h in responses], axis=0)


def interval_changes(values: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """(S,) P[k] = |x_k - x_k-1|, the change over the log interval that ends at sample k; P[0] the jump from
    ``start`` to x_0 (0 without: no jump). A non-finite change is inf (nothing can be bounded through it)."""
    x = np.asarray(values, float)
    first = 0.0 if start is None else float(np.linalg.norm(x[0] - start))
    p = np.concatenate([[first], np.linalg.norm(np.diff(x, axis=0), axis=1)])
    return np.where(np.isfinite(p), p, np.inf)


def convolve_changes(weights: np.ndarray, changes: np.ndarray) -> np.ndarray:
    """(S,) sum_b w_b P[k - b]: each row's bound through one impulse response (block weights w) from the
    measured changes P (``interval_changes``), every row its own (a step weighs once, where it happened)."""
    finite = np.where(np.isfinite(changes), changes, 0.0)
    out = np.convolve(finite, weights)[:len(changes)]
    bad = np.convolve(~np.isfinite(changes), weights > 0)[:len(changes)] > 0
    return np.where(bad, np.inf, out)


def _worst(per_row: np.ndarray, inside: np.ndarray) -> float | None:
    v = per_row[inside]
    return float(v.max()) if len(v) and np.all(np.isfinite(v)) else None


def observer_rows(b1: float, b2: float, dt: float, steps: int, changes: np.ndarray,
                  offset: np.ndarray) -> np.ndarray | None:
    """(S,) the bound on |e_2| at each logged row: the disturbance's changes through the observer
    (``discrete_observer``: block weights of its impulse response), plus the change over the next interval
    (the row's total disturbance is taken at the step's start, its estimate after the step's update) and the
    row's ``offset`` (the rotor force's rotation within a step, which the observer sees and the logged total
    disturbance does not). None when the observer is unstable."""
    h = impulse_response(discrete_observer(b1, b2, dt), [0.0, 1.0], [0.0, 1.0])
    if h is None:
        return None
    after = np.concatenate([changes[1:], changes[-1:]])
    return convolve_changes(block_weights(h, steps), changes) + after + offset


def tight_observer_bound(b1: float, b2: float, dt: float, steps: int, changes: np.ndarray, offset: np.ndarray,
                         inside: np.ndarray) -> dict | None:
    """The tight bound of Theorem 1's measured error |e_2| over the window (``observer_rows``)."""
    rows = observer_rows(b1, b2, dt, steps, changes, offset)
    bound = None if rows is None else _worst(rows, inside)
    if bound is None:
        return None
    h = impulse_response(discrete_observer(b1, b2, dt), [0.0, 1.0], [0.0, 1.0])
    return {"bound": bound, "l1_gain_s": float(np.abs(h).sum() * dt),
            "block_gain": float(block_weights(h, steps).sum()), "change_max": float(changes[inside].max()),
            "rotation_offset_max": float(offset[inside].max()), "log_steps": steps, "dt_s": dt}


def tight_inner_bound(kp, kd, b1: float, b2: float, dt: float, steps: int, changes: np.ndarray, offset: np.ndarray,
                      setpoint_changes: np.ndarray, inside: np.ndarray) -> dict | None:
    """|[loop error, e_2]| <= sqrt(B_e^2 + B_2^2) at each row, the worst over the window: B_2 the observer's
    (``observer_rows``), B_e the loop error's from the disturbance's changes (through e_2) and from the
    setpoint's, u_k = (v_d,k+1 - v_d,k) - dt k_d / (1 + k_d) v_d'_k, which adds up over a log interval to at
    most (1 + k_d / (1 + k_d)) |Delta v_d| (eq. 16 with the exact derivative v_d' it is given)."""
    kp, kd = np.broadcast_to(kp, 3), np.broadcast_to(kd, 3)
    phis = [discrete_inner_loop(float(p), float(d), b1, b2, dt) for p, d in zip(kp, kd)]
    h_d = _axes_response([impulse_response(ph, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]) for ph in phis])
    h_u = _axes_response([impulse_response(ph, [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]) for ph in phis])
    obs = observer_rows(b1, b2, dt, steps, changes, offset)
    if h_d is None or h_u is None or obs is None:
        return None
    factor = float(np.max(1.0 + kd / (1.0 + kd)))
    from_d = convolve_changes(block_weights(h_d, steps), changes)
    from_u = factor * convolve_changes(block_weights(h_u, steps), setpoint_changes)
    bound = _worst(np.hypot(from_d + from_u, obs), inside)
    if bound is None:
        return None
    return {"bound": bound, "loop_error_bound": float((from_d + from_u)[inside].max()),
            "observer_bound": float(obs[inside].max()), "setpoint_change_max": float(setpoint_changes[inside].max()),
            "log_steps": steps, "dt_s": dt}


# --- what the run has -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Gains:
    """The controller's gains and the simulated world's scales, SI (from the parameter registry)."""

    k: np.ndarray          # (3,) position gain K (eq. 15), 1/s
    k_q: float             # attitude gain (eq. 23), rad/s
    vel_kp: np.ndarray     # (3,) K_v,p (eq. 16)
    vel_kd: np.ndarray     # (3,) K_v,d
    rate_kp: np.ndarray    # (3,) K_w,p (eq. 24)
    rate_kd: np.ndarray    # (3,) K_w,d
    eso_f: tuple[float, float]   # beta_xi,1, beta_xi,2 (eq. 19)
    eso_m: tuple[float, float]   # beta_zeta,1, beta_zeta,2 (eq. 27)
    eso_pd: bool           # False: the baseline PID (Theorem 2 is about ESO-PD)
    ff_vel: bool
    ff_rate: bool
    mass_scale: float
    inertia_scale: float
    dt_s: float = 1e-3     # the control period 1 / CTL_RATE_HZ: the observers are forward-Euler at this step

    @classmethod
    def from_params(cls, values: dict | None = None) -> "Gains":
        """Registry defaults with ``values`` (user units, as a mission's [params]) on top."""
        p = {**params_mod.defaults(), **params_mod.validated(values or {})}
        si = {name: v * params_mod.BY_NAME[name].scale for name, v in p.items()}
        axes = lambda prefix: np.array([si[f"{prefix}_{a}"] for a in "XYZ"])  # noqa: E731
        bw = si["ESO_BW_SCALE"]  # the observers' bandwidth scale, as the core applies it
        return cls(k=axes("POS_K"), k_q=si["ATT_K_Q"], vel_kp=axes("VEL_KP"), vel_kd=axes("VEL_KD"),
                   rate_kp=axes("RATE_KP"), rate_kd=axes("RATE_KD"),
                   eso_f=(bw * si["ESO_F_B1"], bw * bw * si["ESO_F_B2"]),
                   eso_m=(bw * si["ESO_M_B1"], bw * bw * si["ESO_M_B2"]),
                   eso_pd=int(si["CTL_TYPE"]) != CTL_PID, ff_vel=si["CTL_FF_VEL"] != 0, ff_rate=si["CTL_FF_RATE"] != 0,
                   mass_scale=si["SIM_MASS_SCALE"], inertia_scale=si["SIM_J_SCALE"], dt_s=1.0 / si["CTL_RATE_HZ"])


@dataclass(frozen=True)
class DisturbanceBounds:
    """Assumptions 1 and 2 given as numbers: |dF_delta/dt| <= force_rate_n_s (N/s, world) and
    |dM_delta/dt| <= moment_rate_nm_s (N m/s, body). None: measured from the run."""

    force_rate_n_s: float | None = None
    moment_rate_nm_s: float | None = None


@dataclass
class Bound:
    """One entry of the certificate."""

    theorem: str
    what: str
    unit: str
    bound: float | None
    measured: float | None
    holds: bool | None = None
    constants: dict = field(default_factory=dict)
    tight_bound: float | None = None    # the same error's bound from the discrete error dynamics (``tight_*``)
    tight_holds: bool | None = None
    tight_constants: dict = field(default_factory=dict)

    def __post_init__(self):
        slack = max(HOLDS_ATOL, RESOLUTION.get(self.unit, 0.0))
        if self.bound is not None and self.measured is not None:
            self.holds = bool(self.measured <= self.bound * (1.0 + HOLDS_RTOL) + slack)
        if self.tight_bound is not None and self.measured is not None:
            self.tight_holds = bool(self.measured <= self.tight_bound * (1.0 + HOLDS_RTOL) + slack)

    def as_dict(self) -> dict:
        return asdict(self)


def _max_norm(values: np.ndarray | None) -> float | None:
    if values is None:
        return None
    n = np.linalg.norm(values, axis=-1)
    n = n[np.isfinite(n)]
    return float(n.max()) if len(n) else None


def rate(time_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Finite-difference rate (S-1, k) between consecutive samples (NaN where either is NaN)."""
    dt = np.diff(time_s)
    return np.diff(values, axis=0) / np.where(dt > 0, dt, np.nan)[:, None]


def reference_rate_rad_s(time_s: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """(S-1, 3) body rate of an attitude reference: the rotation vector of q_k^-1 o q_k+1 per second."""
    step = attitude_error_quat(quat[:-1], quat[1:])
    w, v = step[:, 0], step[:, 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, np.abs(w))
    axis = v * (np.sign(np.where(w == 0, 1.0, w)) / np.where(s > 0, s, 1.0))[:, None]
    dt = np.diff(time_s)
    return axis * (angle / np.where(dt > 0, dt, np.nan))[:, None]


KERNEL, RECONSTRUCTED = "kernel", "reconstructed"   # where the total disturbance of a flight came from


def total_disturbance_source(flight: FlightData) -> str | None:
    """KERNEL when the flight carries the core's total-disturbance channels (OUT rows, or a log with the
    TDIST_F/TDIST_M vectors), RECONSTRUCTED when only the parts to rebuild it from are there (an older
    log), None without either."""
    if _has(flight.total_dist_force_ned_n) or _has(flight.total_dist_moment_frd_nm):
        return KERNEL
    if flight.dist_force_ned_n is not None or flight.dist_moment_frd_nm is not None:
        return RECONSTRUCTED
    return None


def _has(values: np.ndarray | None) -> bool:
    return values is not None and bool(np.isfinite(values).any())


def total_disturbance(flight: FlightData, af: Airframe, gains: Gains) -> tuple[np.ndarray | None, np.ndarray | None]:
    """xi_2 (m/s^2, world) and zeta_2 (rad/s^2, body): the total disturbances that the observers (19),
    (27) estimate. From the core's own columns (m_nom xi_2 and J_nom zeta_2 of the plant's rates of
    change) when the flight has them, else rebuilt from its parts (``reconstructed_total_disturbance``)."""
    if total_disturbance_source(flight) != KERNEL:
        return reconstructed_total_disturbance(flight, af, gains)
    force, moment = flight.total_dist_force_ned_n, flight.total_dist_moment_frd_nm
    return (None if force is None else force / af.mass_kg,
            None if moment is None else moment / np.asarray(af.inertia_kg_m2))


def reconstructed_total_disturbance(flight: FlightData, af: Airframe,
                                    gains: Gains) -> tuple[np.ndarray | None, np.ndarray | None]:
    """xi_2 and zeta_2 rebuilt from the log, for logs without the core's columns: the external disturbance
    plus the mismatch of the true mass and inertia against the nominal ones the controller uses, with the
    applied wrench = requested - lost (ideal actuators), and the gyroscopic term -J^-1 (omega x J omega)
    of the rotation. Ground contact is not in the log: on the ground this misses the reaction force.
    None without the channels."""
    m_nom, j_nom = af.mass_kg, np.asarray(af.inertia_kg_m2)
    m_true, j_true = m_nom * gains.mass_scale, j_nom * gains.inertia_scale
    xi2 = zeta2 = None
    if flight.dist_force_ned_n is not None:
        xi2 = flight.dist_force_ned_n / m_true
        if gains.mass_scale != 1.0 and flight.cmd_force_ned_n is not None and flight.lost_force_frd_n is not None:
            lost_ned = np.array([rotation_matrix(q) @ f if np.isfinite(q).all() else np.full(3, np.nan)
                                 for q, f in zip(flight.quat, flight.lost_force_frd_n)])
            xi2 = xi2 + (flight.cmd_force_ned_n - lost_ned) * (1.0 / m_true - 1.0 / m_nom)
    if flight.dist_moment_frd_nm is not None:
        moment = flight.dist_moment_frd_nm.copy()
        w = flight.omega_frd_rad_s
        if w is not None:
            moment -= np.cross(w, w * j_true)
        zeta2 = moment / j_true
        if gains.inertia_scale != 1.0 and flight.cmd_moment_frd_nm is not None and flight.lost_moment_frd_nm is not None:
            zeta2 = zeta2 + (flight.cmd_moment_frd_nm - flight.lost_moment_frd_nm) * (1.0 / j_true - 1.0 / j_nom)
    return xi2, zeta2


def total_disturbance_wrench(flight: FlightData, af: Airframe,
                             gains: Gains) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The total disturbances as the observers' estimates are logged, m_nom xi_2 (N, world) and J_nom
    zeta_2 (N m, body): F_delta and M_delta of Assumptions 1 and 2, and the "true" curves of the figures.
    The core's columns themselves when the flight has them."""
    if total_disturbance_source(flight) == KERNEL:
        return flight.total_dist_force_ned_n, flight.total_dist_moment_frd_nm
    xi2, zeta2 = reconstructed_total_disturbance(flight, af, gains)
    return (None if xi2 is None else xi2 * af.mass_kg,
            None if zeta2 is None else zeta2 * np.asarray(af.inertia_kg_m2))


# --- the certificate ------------------------------------------------------------------------------

def _window_pairs(inside: np.ndarray) -> np.ndarray:
    """Which consecutive pairs (k, k+1) lie inside the window (for rates)."""
    return inside[:-1] & inside[1:]


def _rate_max(flight: FlightData, values: np.ndarray | None, pairs: np.ndarray) -> float | None:
    return None if values is None else _max_norm(rate(flight.time_s, values)[pairs])


def _h_max(measured_truth: float | None, measured_estimate: float | None, given: float | None) -> tuple[float | None, str]:
    """h_max of Theorems 1-2 and where it came from: the given bound, else the larger of the measured
    rates of the total disturbance and of the observer's estimate of it."""
    if given is not None:
        return given, "given"
    found = [v for v in (measured_truth, measured_estimate) if v is not None]
    return (max(found), "measured") if found else (None, "none")


def certify(flight: FlightData, inside: np.ndarray, af: Airframe, gains: Gains,
            given: DisturbanceBounds = DisturbanceBounds()) -> dict[str, dict]:
    """The certificate of ``flight`` over the samples ``inside`` (the evaluation window): name ->
    Bound.as_dict(). Entries whose channels the flight lacks are left out (all of them for an empty window)."""
    if not np.any(inside):
        return {}
    pairs = _window_pairs(inside)
    xi2, zeta2 = total_disturbance(flight, af, gains)
    f_delta, m_delta = total_disturbance_wrench(flight, af, gains)
    j_nom = np.asarray(af.inertia_kg_m2)
    xi2_hat = None if flight.eso_force_ned_n is None else flight.eso_force_ned_n / af.mass_kg
    zeta2_hat = None if flight.eso_moment_frd_nm is None else flight.eso_moment_frd_nm / j_nom
    entries: dict[str, Bound] = {}

    # Assumptions 1, 2: the rates of the total disturbances (unmodelled effects and external disturbance,
    # at the nominal mass and inertia) against the given bounds
    source = {"total_disturbance_source": total_disturbance_source(flight)}
    f_rate = _rate_max(flight, f_delta, pairs)
    m_rate = _rate_max(flight, m_delta, pairs)
    if given.force_rate_n_s is not None:
        entries["assumption_1_force_rate"] = Bound("Assumption 1", "|dF_delta/dt| of the total disturbance",
                                                   "N/s", given.force_rate_n_s, f_rate, constants=dict(source))
    if given.moment_rate_nm_s is not None:
        entries["assumption_2_moment_rate"] = Bound("Assumption 2", "|dM_delta/dt| of the total disturbance",
                                                    "N m/s", given.moment_rate_nm_s, m_rate, constants=dict(source))

    # F_delta, M_delta are at the nominal mass and inertia (xi_2 = F_delta / m, zeta_2 = J^-1 M_delta, eqs. 18, 26)
    m_nom, j_nom_min = af.mass_kg, float(np.min(j_nom))
    loops = (
        ("force", "velocity", xi2, xi2_hat, gains.eso_f, gains.vel_kp, gains.vel_kd, flight.vel_sp_ned_m_s,
         flight.vel_ned_m_s, given.force_rate_n_s, m_nom, "m/s^2", "m/s"),
        ("moment", "rate", zeta2, zeta2_hat, gains.eso_m, gains.rate_kp, gains.rate_kd, flight.omega_sp_frd_rad_s,
         flight.omega_frd_rad_s, given.moment_rate_nm_s, j_nom_min, "rad/s^2", "rad/s"),
    )
    eps = {}
    for name, loop, total, estimate, (b1, b2), kp, kd, sp, actual, given_rate, inertia, unit, sp_unit in loops:
        given_h = None if given_rate is None else given_rate / inertia   # |J^-1 dM/dt| <= |dM/dt| / J_min
        h, h_source = _h_max(_rate_max(flight, total, pairs), _rate_max(flight, estimate, pairs), given_h)
        e2 = None if total is None or estimate is None else (total - estimate)
        tight_in = None if total is None else _tight_inputs(flight, inside, total, name == "force", sp, actual, af,
                                                             gains)
        if h is not None and e2 is not None:
            r = observer_radius(b1, b2, h)
            tight = None if tight_in is None else tight_observer_bound(b1, b2, gains.dt_s, tight_in["steps"],
                                                                      tight_in["changes"], tight_in["offset"], inside)
            entries[f"theorem_1_{name}_observer"] = Bound(
                "Theorem 1", f"|e_o| of the {name} observer (measured: its disturbance part e_2)", unit,
                None if r is None else r.rigorous, _max_norm(e2[inside]),
                constants={"beta1": b1, "beta2": b2, "h_max": h, "h_max_source": h_source, **source,
                           **({} if r is None else {"paper_bound": r.paper, "lambda_max_P": r.lambda_max,
                                                    "lambda_min_P": r.lambda_min})},
                tight_bound=None if tight is None else tight["bound"], tight_constants=tight or {})
        if sp is None or actual is None:
            continue
        err = sp - actual
        eps[loop] = _max_norm(err[inside])
        d_dot = _rate_max(flight, sp, pairs)
        if gains.eso_pd and h is not None and e2 is not None and d_dot is not None:
            r = inner_loop_radius(kp, kd, b1, b2, h, d_dot)
            tight = None if tight_in is None or tight_in["saturated"] else tight_inner_bound(
                kp, kd, b1, b2, gains.dt_s, tight_in["steps"], tight_in["changes"], tight_in["offset"],
                tight_in["setpoint_changes"], inside)
            entries[f"theorem_2_{loop}_loop"] = Bound(
                "Theorem 2", f"|e_cl| of the {loop} loop (measured: |[{loop} error, e_2]|)", f"{sp_unit}, {unit}",
                None if r is None else r.rigorous, _max_norm(np.hstack([err, e2])[inside]),
                constants={"kp": kp.tolist(), "kd": kd.tolist(), "h_max": h, "h_max_source": h_source,
                           "d_dot_max": d_dot,
                           **({} if r is None else {"paper_bound": r.paper, "lambda_max_P": r.lambda_max,
                                                    "lambda_min_P": r.lambda_min})},
                tight_bound=None if tight is None else tight["bound"],
                tight_constants=tight or ({"note": "saturated in the window: the linear loop does not apply"}
                                          if tight_in is not None and tight_in["saturated"] else {}))

    if eps.get("rate") is not None and flight.quat_sp is not None and np.isfinite(flight.quat_sp[inside]).any():
        steps = reference_steps(attitude_error_rad(flight.quat_sp[:-1], flight.quat_sp[1:]))
        w_ref = 0.0 if gains.ff_rate else (
            _max_norm(reference_rate_rad_s(flight.time_s, flight.quat_sp)[pairs & ~steps]) or 0.0)
        region = attitude_region(eps["rate"], gains.k_q, w_ref)
        error = attitude_error_rad(flight.quat, flight.quat_sp)
        bound, start = _from_resets(None if region is None else region, error, inside, steps)
        constants = {"k_q": gains.k_q, "eps_omega": eps["rate"], "omega_ref_max": w_ref,
                     "region_deg": _deg(region), "reset_error_deg": _deg(start), "reference_steps": int(steps[pairs].sum())}
        entries["theorem_3_condition"] = Bound("Theorem 3", "k_q > eps_omega + omega_ref_max (the region exists)",
                                               "rad/s", gains.k_q, eps["rate"] + w_ref, constants=constants)
        entries["theorem_3_attitude"] = Bound(
            "Theorem 3", "attitude error <= max(2 asin((eps_omega + omega_ref_max) / k_q), error after a reset)",
            "deg", _deg(bound), _deg(_max_norm(error[inside][:, None])), constants=constants)
    if eps.get("velocity") is not None and flight.pos_sp_ned_m is not None and np.isfinite(flight.pos_sp_ned_m[inside]).any():
        steps = reference_steps(np.linalg.norm(np.diff(flight.pos_sp_ned_m, axis=0), axis=1))
        p_dot = _max_norm(rate(flight.time_s, flight.pos_sp_ned_m)[pairs & ~steps]) or 0.0
        ball = position_radius(eps["velocity"], p_dot, gains.k)
        error = np.linalg.norm(flight.pos_sp_ned_m - flight.pos_ned_m, axis=1)
        bound, start = _from_resets(ball, error, inside, steps)
        entries["theorem_4_position"] = Bound(
            "Theorem 4", "|p_e| <= max((eps_v + beta_p_d_dot) / k, |p_e| after a reset)", "m", bound,
            _max_norm(error[inside][:, None]),
            constants={"k": gains.k.tolist(), "eps_v": eps["velocity"], "p_d_dot_max": p_dot, "ball_m": ball,
                       "reset_error_m": start, "reference_steps": int(steps[pairs].sum())})
    return {name: b.as_dict() for name, b in entries.items()}


def _tight_inputs(flight: FlightData, inside: np.ndarray, total: np.ndarray, force: bool, sp: np.ndarray | None,
                  actual: np.ndarray | None, af: Airframe, gains: Gains) -> dict | None:
    """What the tight bounds measure from the log: the changes of the disturbance D the observer sees (xi_2
    with, for the force, the rotation of the rotor force within a step, (dt / 2) omega x F / m in the world
    frame, whose size is each row's ``offset``; the observer starts from no estimate: a jump of D at the
    first row), the changes of the loop's setpoint (the loop starts from the state: a jump of its first
    error), the control steps per log interval, and whether the allocation saturated in the window."""
    t = flight.time_s
    if len(t) < 2 or not np.any(inside):
        return None
    steps = max(1, int(round(float(np.median(np.diff(t))) / gains.dt_s)))
    values, offset = total, np.zeros(len(t))
    if force and flight.omega_frd_rad_s is not None and flight.cmd_force_ned_n is not None:
        rot = np.array([rotation_matrix(q) if np.isfinite(q).all() else np.full((3, 3), np.nan) for q in flight.quat])
        applied = flight.cmd_force_ned_n - (np.einsum("kij,kj->ki", rot, flight.lost_force_frd_n)
                                            if flight.lost_force_frd_n is not None else 0.0)
        turn = 0.5 * gains.dt_s * np.cross(np.einsum("kij,kj->ki", rot, flight.omega_frd_rad_s), applied) / af.mass_kg
        values = total + turn
        offset = np.linalg.norm(turn, axis=1)
    setpoint = None if sp is None or actual is None else interval_changes(sp, actual[0])
    saturated = bool(flight.saturated is not None and np.any(flight.saturated[inside]))
    return {"steps": steps, "changes": interval_changes(values, np.zeros(3)), "offset": offset,
            "setpoint_changes": setpoint, "saturated": saturated}


def reference_steps(change: np.ndarray) -> np.ndarray:
    """(S-1,) bool: the pairs of samples across which a reference jumps (a step, not a rate): its change
    (m or rad) exceeds STEP_FLOOR and STEP_RATIO times the change across both neighbouring pairs. A ramp's
    start is no step (its next pair moves as much); a setpoint stream slower than the log (20 Hz targets
    in a 50 Hz log) is a staircase of steps, which is what the vehicle tracked."""
    c = np.nan_to_num(np.asarray(change, dtype=float), nan=0.0)
    before = np.concatenate([[0.0], c[:-1]])
    after = np.concatenate([c[1:], [0.0]])
    return (c > STEP_FLOOR) & (c > STEP_RATIO * np.maximum(before, after))


def _from_resets(bound: float | None, error: np.ndarray, inside: np.ndarray,
                 steps: np.ndarray) -> tuple[float | None, float | None]:
    """Theorems 3 and 4 say the error does not grow while it is outside their region. From a reset (the
    window's first sample, and each sample right after a step of the reference) the error may start
    outside: the bound is then the larger of the region and the error at a reset. Returns (that bound,
    the largest error at a reset); (None, ...) when the region does not exist."""
    resets = np.concatenate([[False], steps]) & inside
    resets[np.flatnonzero(inside)[0]] = True
    at_reset = error[resets]
    at_reset = at_reset[np.isfinite(at_reset)]
    start = float(at_reset.max()) if len(at_reset) else None
    if bound is None:
        return None, start
    return (bound if start is None else max(bound, start)), start


def _deg(value: float | None) -> float | None:
    return None if value is None else math.degrees(value)


def holds(certificate: dict[str, dict]) -> bool | None:
    """True when every entry that could be judged holds, False when one fails, None when none could."""
    judged = [e["holds"] for e in certificate.values() if e["holds"] is not None]
    return all(judged) if judged else None
