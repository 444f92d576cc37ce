"""Start-up check: are the observers and loops stable at the chosen control rate?

The ESOs (eqs. 19, 27) are integrated by forward Euler at the control rate, so gains that are
stable in continuous time (eqs. 39-45) can be unstable in discrete time: with Table 1's
beta1 = 300, beta2 = 30000 the observer poles sit at |s| = 173 rad/s and need a rate well
above beta2 / beta1 = 100 Hz; a plant that reacts more strongly than the controller
assumes (true inertia below the nominal one) needs more (docs/control.md).

Per axis, the loop is linear once the reduced dynamics hold: a double integrator
(position, velocity) or its rotational twin (small-angle attitude, rate) with input gain b
(the true 1/m or 1/J) driven by the controller's nominal gain b_hat. ``closed_loop_matrix``
writes one control period of that discrete loop (outer P loop, PD law, ESO or PID integrator,
zero-order-hold plant) as a matrix; the loop is stable when its spectral radius is below one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tiltsitl.base.params import CTL_PID, ROW


@dataclass(frozen=True)
class AxisLoop:
    """One axis of a cascade: outer gain k (1/s), PD gains kp, kd, observer beta1, beta2, PID ki,
    and plant_gain_ratio = true input gain / nominal (1 / SIM_J_SCALE for rotation)."""

    k: float
    kp: float
    kd: float
    beta1: float
    beta2: float
    ki: float
    plant_gain_ratio: float
    pid: bool


def closed_loop_matrix(a: AxisLoop, dt: float) -> np.ndarray:
    """One control period of the per-axis loop, state [x, x_dot, z1, z2 or integral] (4x4).

    u/b_hat = F0 - z2 (ESO-PD, eqs. 17, 20) or F0 + ki * integral (PID), with
    F0 = (kp e + kd e_ref_dot) / (1 + kd), e = -k x - x_dot, e_ref_dot = -k x_dot."""
    c = 1.0 / (1.0 + a.kd)
    # F0 as a row over the state: kp (-k x - xd) + kd (-k xd)
    F0 = c * np.array([-a.kp * a.k, -a.kp - a.kd * a.k, 0.0, 0.0])
    if a.pid:
        u = F0 + np.array([0.0, 0.0, 0.0, a.ki])       # nominal acceleration command
    else:
        u = F0 - np.array([0.0, 0.0, 0.0, 1.0])
    b = a.plant_gain_ratio
    M = np.zeros((4, 4))
    M[0] = np.array([1.0, dt, 0.0, 0.0]) + 0.5 * dt * dt * b * u   # exact ZOH of the double integrator
    M[1] = np.array([0.0, 1.0, 0.0, 0.0]) + dt * b * u
    if a.pid:
        e_row = np.array([-a.k, -1.0, 0.0, 0.0])                  # integral of the inner-loop error
        M[2] = np.array([0.0, 0.0, 1.0, 0.0])                     # (z1 unused by the PID)
        M[3] = np.array([0.0, 0.0, 0.0, 1.0]) + dt * e_row
    else:
        innov = np.array([0.0, 1.0, -1.0, 0.0])                   # y - z1 (eq. 19)
        M[2] = np.array([0.0, 0.0, 1.0, 0.0]) + dt * (u + np.array([0.0, 0.0, 0.0, 1.0]) + a.beta1 * innov)
        M[3] = np.array([0.0, 0.0, 0.0, 1.0]) + dt * a.beta2 * innov
    return M


def spectral_radius(a: AxisLoop, rate_hz: float) -> float:
    M = closed_loop_matrix(a, 1.0 / rate_hz)
    if a.pid:  # the PID does not use z1: drop its (constant) state
        M = np.delete(np.delete(M, 2, axis=0), 2, axis=1)
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def axis_loops(row: np.ndarray) -> dict[str, AxisLoop]:
    """The six axis loops of a core parameter row, named like 'translation x'."""
    pid = int(row[ROW.CTL_TYPE]) == CTL_PID
    bw = row[ROW.ESO_BW_SCALE]  # the observers' bandwidth scale (as the core applies it)
    loops = {}
    for i, ax in enumerate("xyz"):
        loops[f"translation {ax}"] = AxisLoop(
            k=row[ROW.POS_K_X + i], kp=row[ROW.VEL_KP_X + i], kd=row[ROW.VEL_KD_X + i],
            beta1=bw * row[ROW.ESO_F_B1], beta2=bw * bw * row[ROW.ESO_F_B2], ki=row[ROW.PID_VEL_KI],
            plant_gain_ratio=1.0 / row[ROW.SIM_MASS_SCALE], pid=pid)
        # small angles: q_ve = theta / 2, so omega_d = k_q q_ve acts as an outer gain k_q / 2
        loops[f"rotation {ax}"] = AxisLoop(
            k=0.5 * row[ROW.ATT_K_Q], kp=row[ROW.RATE_KP_X + i], kd=row[ROW.RATE_KD_X + i],
            beta1=bw * row[ROW.ESO_M_B1], beta2=bw * bw * row[ROW.ESO_M_B2], ki=row[ROW.PID_RATE_KI],
            plant_gain_ratio=1.0 / row[ROW.SIM_J_SCALE], pid=pid)
    return loops


def worst_spectral_radii(rows: np.ndarray) -> np.ndarray:
    """(N,) for parameter rows (N, ROW): the largest spectral radius of each row's six axis loops,
    max over axis_loops(row) of spectral_radius, for a batch at once. The matrices are those of
    closed_loop_matrix, operation for operation (so the same floats); each distinct one is solved once."""
    rows = np.atleast_2d(rows)
    col, six = ROW, np.ones(6)

    def loops(trans, rot) -> np.ndarray:  # (N, 6) in axis_loops' order: translation x, rotation x, ...
        return np.stack([v for i in range(3) for v in (trans(i), rot(i))], axis=1)

    k = loops(lambda i: rows[:, col.POS_K_X + i], lambda i: 0.5 * rows[:, col.ATT_K_Q])
    kp = loops(lambda i: rows[:, col.VEL_KP_X + i], lambda i: rows[:, col.RATE_KP_X + i])
    kd = loops(lambda i: rows[:, col.VEL_KD_X + i], lambda i: rows[:, col.RATE_KD_X + i])
    bw = rows[:, col.ESO_BW_SCALE]
    beta1 = loops(lambda i: bw * rows[:, col.ESO_F_B1], lambda i: bw * rows[:, col.ESO_M_B1])
    beta2 = loops(lambda i: bw * bw * rows[:, col.ESO_F_B2], lambda i: bw * bw * rows[:, col.ESO_M_B2])
    ki = loops(lambda i: rows[:, col.PID_VEL_KI], lambda i: rows[:, col.PID_RATE_KI])
    b = loops(lambda i: 1.0 / rows[:, col.SIM_MASS_SCALE], lambda i: 1.0 / rows[:, col.SIM_J_SCALE])
    dt = (1.0 / rows[:, col.CTL_RATE_HZ])[:, None] * six
    pid = (rows[:, col.CTL_TYPE].astype(int) == CTL_PID)[:, None] & (six > 0)
    zero, one = np.zeros_like(k), np.ones_like(k)
    c = 1.0 / (1.0 + kd)
    F0 = np.stack([c * (-kp * k), c * (-kp - kd * k), c * zero, c * zero], axis=-1)
    u = np.where(pid[..., None], F0 + np.stack([zero, zero, zero, ki], axis=-1),
                 F0 - np.array([0.0, 0.0, 0.0, 1.0]))
    M = np.empty(k.shape + (4, 4))
    M[..., 0, :] = np.stack([one, dt, zero, zero], axis=-1) + (0.5 * dt * dt * b)[..., None] * u
    M[..., 1, :] = np.array([0.0, 1.0, 0.0, 0.0]) + (dt * b)[..., None] * u
    innov = np.array([0.0, 1.0, -1.0, 0.0])
    e3 = np.array([0.0, 0.0, 0.0, 1.0])
    M[..., 2, :] = np.where(pid[..., None], np.array([0.0, 0.0, 1.0, 0.0]),
                            np.array([0.0, 0.0, 1.0, 0.0]) + dt[..., None] * (u + e3 + beta1[..., None] * innov))
    M[..., 3, :] = np.where(pid[..., None], e3 + dt[..., None] * np.stack([-k, -one, zero, zero], axis=-1),
                            e3 + (dt * beta2)[..., None] * innov)
    rho = np.empty(k.shape)
    for is_pid, keep in ((False, [0, 1, 2, 3]), (True, [0, 1, 3])):  # the PID does not use z1: drop it
        sel = pid == is_pid
        if not sel.any():
            continue
        mats = M[sel][:, keep][:, :, keep]
        distinct, back = np.unique(mats.reshape(len(mats), -1), axis=0, return_inverse=True)
        radii = np.max(np.abs(np.linalg.eigvals(distinct.reshape(-1, len(keep), len(keep)))), axis=-1)
        rho[sel] = radii[back.ravel()]
    return rho.max(axis=1)


def minimum_stable_rate_hz(a: AxisLoop, lo: float = 1.0, hi: float = 1e6) -> float | None:
    """Lowest control rate (within 1 %) at which the axis loop is stable, by bisection; None if
    it is not stable even at ``hi`` (the continuous-time loop itself is unstable)."""
    if spectral_radius(a, hi) >= 1.0:
        return None
    if spectral_radius(a, lo) < 1.0:
        return lo
    while hi / lo > 1.01:
        mid = (lo * hi) ** 0.5
        lo, hi = (lo, mid) if spectral_radius(a, mid) < 1.0 else (mid, hi)
    return hi


def check(row: np.ndarray) -> None:
    """Raise ValueError saying which loop is unstable at CTL_RATE_HZ, and what rate it would need."""
    rate = float(row[ROW.CTL_RATE_HZ])
    for name, a in axis_loops(row).items():
        rho = spectral_radius(a, rate)
        if rho < 1.0:
            continue
        need = minimum_stable_rate_hz(a)
        which = "PID" if a.pid else f"observer (beta1 = {a.beta1:g}, beta2 = {a.beta2:g})"
        hint = (f"it needs CTL_RATE_HZ above {need:.0f} Hz" if need is not None
                else "the gains are unstable at any rate")
        raise ValueError(
            f"CTL_RATE_HZ = {rate:g} Hz: the {name} loop with its {which} is unstable in discrete time "
            f"(spectral radius {rho:.3f} >= 1, true/nominal plant gain {a.plant_gain_ratio:g}); {hint}"
        )
