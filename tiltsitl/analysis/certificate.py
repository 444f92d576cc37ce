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
                   mass_scale=si["SIM_MASS_SCALE"], inertia_scale=si["SIM_J_SCALE"])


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

    def __post_init__(self):
        if self.bound is not None and self.measured is not None:
            slack = max(HOLDS_ATOL, RESOLUTION.get(self.unit, 0.0))
            self.holds = bool(self.measured <= self.bound * (1.0 + HOLDS_RTOL) + slack)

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
        if h is not None and e2 is not None:
            r = observer_radius(b1, b2, h)
            entries[f"theorem_1_{name}_observer"] = Bound(
                "Theorem 1", f"|e_o| of the {name} observer (measured: its disturbance part e_2)", unit,
                None if r is None else r.rigorous, _max_norm(e2[inside]),
                constants={"beta1": b1, "beta2": b2, "h_max": h, "h_max_source": h_source, **source,
                           **({} if r is None else {"paper_bound": r.paper, "lambda_max_P": r.lambda_max,
                                                    "lambda_min_P": r.lambda_min})})
        if sp is None or actual is None:
            continue
        err = sp - actual
        eps[loop] = _max_norm(err[inside])
        d_dot = _rate_max(flight, sp, pairs)
        if gains.eso_pd and h is not None and e2 is not None and d_dot is not None:
            r = inner_loop_radius(kp, kd, b1, b2, h, d_dot)
            entries[f"theorem_2_{loop}_loop"] = Bound(
                "Theorem 2", f"|e_cl| of the {loop} loop (measured: |[{loop} error, e_2]|)", f"{sp_unit}, {unit}",
                None if r is None else r.rigorous, _max_norm(np.hstack([err, e2])[inside]),
                constants={"kp": kp.tolist(), "kd": kd.tolist(), "h_max": h, "h_max_source": h_source,
                           "d_dot_max": d_dot,
                           **({} if r is None else {"paper_bound": r.paper, "lambda_max_P": r.lambda_max,
                                                    "lambda_min_P": r.lambda_min})})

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
