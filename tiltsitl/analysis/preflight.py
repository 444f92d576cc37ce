"""The pre-flight check: does a run's reference ask for more than the rotors can make?

Two wanted wrenches, each checked against the attainable set (``allocation.attainable``) at its attitude:

- the reference's own: the rigid-body inverse of the reference trajectory (eqs. 5, 8 solved for the
  rotor wrench), F = m a_d - m g e_3 - F_delta(t) (world NED) and M = J omega_d' + omega_d x J omega_d
  - M_delta(t) (body FRD), with the true mass and inertia of the run (SIM_MASS_SCALE, SIM_J_SCALE), the
  exact derivatives of the reference (``reference.trajectory``) and the disturbance the run declares
  (SIM_DIST_TYPE ...), at the reference's attitude. It says whether flying the reference perfectly is
  possible at all.
- the controller's first answer to a jump of the reference (a step, and the start when the vehicle is
  not where the reference begins, as case c starts on the ground): a reference that jumps has no
  derivative there, and what is asked is the control law's answer to the jump. It is the core's own
  wanted wrench of that step (one control step of the compiled core), from the run's initial state at
  t = 0 and, for a later jump, from rest on the reference just before it with the observers holding the
  declared disturbance.

``check`` returns every shortfall with its time; the runner prints them before the run flies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tiltsitl import core
from tiltsitl.allocation import attainable
from tiltsitl.base.airframe import Airframe
from tiltsitl.base.layout import CTRL, OUT, SETPOINT
from tiltsitl.base.params import ROW
from tiltsitl.plant.disturbance import disturbance_of, profile

CHECK_HZ = 100.0         # reference samples per second checked
MAX_LP = 40              # at most this many samples of a run go to the linear program (the worst are found among them)


@dataclass(frozen=True)
class Shortfall:
    """A wanted wrench the rotors cannot make: when, what kind (``reference`` or ``step``), how much."""

    time_s: float
    kind: str
    force_ned_n: tuple[float, float, float]
    moment_frd_nm: tuple[float, float, float]
    scale: float                  # the share of the wanted wrench the rotors can make (< 1)
    shortfall_force_n: float
    shortfall_moment_nm: float
    until_s: float | None = None  # the last sample of the interval that falls short (reference kind)

    def text(self) -> str:
        when = f"t = {self.time_s:.3f} s" + ("" if self.until_s is None or self.until_s == self.time_s
                                              else f" to {self.until_s:.3f} s")
        what = ("the reference's rigid-body inverse" if self.kind == "reference"
                else "the controller's answer to the reference's jump")
        f, m = np.linalg.norm(self.force_ned_n), np.linalg.norm(self.moment_frd_nm)
        return (f"{when}: {what} asks |F| = {f:.1f} N, |M| = {m:.2f} N m; the rotors make {100 * self.scale:.0f} % "
                f"of it (short by {self.shortfall_force_n:.1f} N, {self.shortfall_moment_nm:.2f} N m)")

    def as_dict(self) -> dict:
        return {"time_s": self.time_s, "until_s": self.until_s, "kind": self.kind,
                "force_ned_n": list(self.force_ned_n), "moment_frd_nm": list(self.moment_frd_nm), "scale": self.scale,
                "shortfall_force_n": self.shortfall_force_n, "shortfall_moment_nm": self.shortfall_moment_nm}


def reference_wrench(run, af: Airframe, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F world NED (S, 3), M body FRD (S, 3), reference attitude (S, 4)): the rigid-body inverse of the
    run's reference at times ``t_s`` (module docstring)."""
    row = core.parameter_row(af, run.params)
    m = af.mass_kg * row[ROW.SIM_MASS_SCALE]
    J = np.asarray(af.inertia_kg_m2) * row[ROW.SIM_J_SCALE]
    sp = run.setpoints(np.asarray(t_s, float))
    acc = sp[:, SETPOINT["acc_ned_m_s2"]]
    w = sp[:, SETPOINT["omega_frd_rad_s"]]
    w_dot = sp[:, SETPOINT["omega_dot_rad_s2"]]
    prof = profile(row)
    dist = [disturbance_of(prof, float(t) - row[ROW.dist_t0_s]) for t in t_s]
    dF = np.array([d[0] for d in dist])
    dM = np.array([d[1] for d in dist])
    F = m * acc - m * af.gravity_m_s2 * np.array([0.0, 0.0, 1.0]) - dF
    M = J * w_dot + np.cross(w, J * w) - dM
    return F, M, sp[:, SETPOINT["quat"]]


def step_wrench(run, af: Airframe, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F world NED, M body FRD, the vehicle's attitude): the core's wanted wrench on the control step at
    ``t_s`` (a jump of the reference), from the run's initial state at t = 0, else from rest on the
    reference just before ``t_s`` with the observers converged on the declared disturbance."""
    if t_s <= 0.0:
        fleet = core.Fleet.create(af, run.params, pos_ned_m=run.initial.pos_ned_m, quat=run.initial.quat)
    else:
        before = run.setpoints(np.array([max(0.0, t_s - 1e-6)]))[0]
        fleet = core.Fleet.create(af, run.params, pos_ned_m=tuple(before[SETPOINT["pos_ned_m"]]),
                                  quat=tuple(before[SETPOINT["quat"]]))
        row = fleet.row[0]
        dF, dM = disturbance_of(profile(row), t_s - row[ROW.dist_t0_s])
        m_nom, m_true = af.mass_kg, af.mass_kg * row[ROW.SIM_MASS_SCALE]
        # at rest the force observer holds xi_2 = (F_delta + (m_true - m) g e_3) / m (eq. 18), the moment
        # observer zeta_2 = J^-1 M_delta (eq. 26): what they converge on
        g = np.array([0.0, 0.0, af.gravity_m_s2])
        fleet.c[0, CTRL["eso_f_z2"]] = (np.asarray(dF) + (m_true - m_nom) * g) / m_nom
        fleet.c[0, CTRL["eso_m_z2"]] = np.asarray(dM) / np.asarray(af.inertia_kg_m2)
        fleet.t = t_s
    rate = float(fleet.row[0, ROW.CTL_RATE_HZ])
    fleet.advance(1.0 / rate, run.setpoints(np.array([t_s])), sp_t0=t_s, sp_dt=1.0 / rate)
    out = fleet.out[0]
    return out[OUT["cmd_force_ned_n"]].copy(), out[OUT["cmd_moment_frd_nm"]].copy(), out[OUT["quat"]].copy()


def jump_times(run) -> list[float]:
    """Where the reference jumps: t = 0 when the run does not start on it, and a step's step time."""
    first = run.setpoints(np.array([0.0]))[0]
    start_off = (np.linalg.norm(first[SETPOINT["pos_ned_m"]] - np.asarray(run.initial.pos_ned_m)) > 1e-9
                 or abs(abs(float(np.dot(first[SETPOINT["quat"]], run.initial.quat))) - 1.0) > 1e-12)
    times = [0.0] if start_off else []
    t_step = getattr(run.trajectory, "step_time_s", None)
    if t_step is not None and 0.0 < t_step < run.duration_s:
        times.append(float(t_step))
    return times


def _shortfall(sets, F, M, q, t, kind, until=None) -> Shortfall | None:
    fit = attainable.fit(sets, F, M, q)
    if fit.fits:
        return None
    return Shortfall(float(t), kind, tuple(map(float, F)), tuple(map(float, M)), fit.scale_inner,
                     fit.shortfall_force_n, fit.shortfall_moment_nm, until)


def check(run, af: Airframe, rate_hz: float = CHECK_HZ) -> list[Shortfall]:
    """Every shortfall of ``run`` on ``af``: the reference's intervals that do not fit (first time, last
    time, the worst sample's shortfall) and each jump whose first answer does not fit; empty when all fit."""
    failed = int(core.parameter_row(af, run.params)[ROW.SIM_MOT_FAIL])
    sets = attainable.rotor_sets(af, failed)
    found = []
    t = np.arange(int(math.floor(run.duration_s * rate_hz)) + 1) / rate_hz
    F, M, q = reference_wrench(run, af, t)
    body = np.array([attainable.body_wrench(f, mo, qq) for f, mo, qq in zip(F, M, q)])
    suspect = np.flatnonzero(~attainable.pseudo_inverse_fits(af, body, failed))
    if len(suspect):
        pick = suspect[np.unique(np.linspace(0, len(suspect) - 1, min(MAX_LP, len(suspect))).astype(int))]
        short = [(i, s) for i in pick if (s := _shortfall(sets, F[i], M[i], q[i], t[i], "reference")) is not None]
        if short:
            worst = min(short, key=lambda x: x[1].scale)[1]
            first, last = t[short[0][0]], t[short[-1][0]]
            found.append(Shortfall(float(first), "reference", worst.force_ned_n, worst.moment_frd_nm, worst.scale,
                                   worst.shortfall_force_n, worst.shortfall_moment_nm, float(last)))
    for tj in jump_times(run):
        Fj, Mj, qj = step_wrench(run, af, tj)
        if (s := _shortfall(sets, Fj, Mj, qj, tj, "step")) is not None:
            found.append(s)
    return sorted(found, key=lambda s: s.time_s)
