"""The stability certificate against independent facts: the Lyapunov equation solved by hand, the
closed-form error of the linear observer and of the inner loop under a ramp disturbance, the worst case
over every bounded disturbance rate (the impulse response's L1 norm, by scipy's expm), the exact
kinematics of a lagging attitude and of a position loop behind a ramp, and a real headless run of
case c: inside every bound, and outside the one whose assumption is broken."""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image
from scipy import integrate, linalg

from tiltsitl.analysis import certificate as cert
from tiltsitl.analysis import results
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base import math3d
from tiltsitl.plant.dynamics import derivative
from tiltsitl.reference import mission
from tiltsitl.runner import simulate_run
from tiltsitl.telemetry import tlog

B1, B2 = 300.0, 30000.0   # Table 1
AF = airframe_mod.load()


def p_by_hand(b1, b2):
    """(A - LC)^T P + P (A - LC) = -I for A - LC = [[-b1, 1], [-b2, 0]], solved entry by entry:
    (2,2): 2 p2 = -1; (1,1): -2 b1 p1 - 2 b2 p2 = -1; (1,2): p1 - b1 p2 - b2 p3 = 0."""
    p2 = -0.5
    p1 = (1.0 + b2) / (2.0 * b1)
    p3 = (p1 - b1 * p2) / b2
    return np.array([[p1, p2], [p2, p3]])


@pytest.mark.parametrize("b1, b2", [(B1, B2), (40.0, 400.0), (7.0, 3.0)])
def test_observer_lyapunov_matrix_is_the_hand_solution(b1, b2):
    np.testing.assert_allclose(cert.lyapunov(cert.observer_matrix(b1, b2)), p_by_hand(b1, b2), rtol=1e-10)
    r = cert.observer_radius(b1, b2, 2.0)
    lam = np.linalg.eigvalsh(p_by_hand(b1, b2))
    assert r.paper == pytest.approx(2 * 2.0 * lam[-1], rel=1e-10)
    assert r.rigorous == pytest.approx(r.paper * math.sqrt(lam[-1] / lam[0]), rel=1e-10)


def test_unstable_gains_have_no_bound():
    assert cert.lyapunov(cert.observer_matrix(-1.0, 5.0)) is None
    assert cert.observer_radius(-1.0, 5.0, 1.0) is None
    assert cert.inner_loop_radius(-1.0, 0.8, B1, B2, 1.0, 0.0) is None


def test_closed_loop_matrix_is_eq_45_written_out():
    kp, kd = 8.0, 0.8
    c = 1 / (1 + kd)
    expected = np.array([[-c * kp, 0.0, c], [0.0, -B1, 1.0], [0.0, -B2, 0.0]])
    np.testing.assert_array_equal(cert.closed_loop_matrix(kp, kd, B1, B2), expected)


def ramp_error(b1, b2, h):
    """Steady observer error under a disturbance ramp of rate h: e_1 = h / b2, e_2 = b1 h / b2 (from
    e_1' = -b1 e_1 + e_2, e_2' = -b2 e_1 + h at rest)."""
    return math.hypot(h / b2, b1 * h / b2)


def worst_case_error(a, e_in, t_end, n=40001):
    """sup over every |h(t)| <= 1 of the error of e' = a e + e_in h: the L1 norm of |exp(a t) e_in|
    (exp(a t_k) e_in by repeated multiplication with one exp(a dt))."""
    t = np.linspace(0.0, t_end, n)
    step = linalg.expm(a * (t[1] - t[0]))
    x, norms = np.asarray(e_in, dtype=float), np.empty(n)
    for i in range(n):
        norms[i] = np.linalg.norm(x)
        x = step @ x
    return integrate.trapezoid(norms, t)


@pytest.mark.parametrize("h", [0.5, 1.4142, 10.0])
def test_observer_bound_covers_the_ramp_and_the_worst_disturbance(h):
    r = cert.observer_radius(B1, B2, h)
    steady = ramp_error(B1, B2, h)
    a = cert.observer_matrix(B1, B2)
    assert np.linalg.norm(np.linalg.solve(a, [0.0, -h])) == pytest.approx(steady, rel=1e-12)
    worst = h * worst_case_error(a, np.array([0.0, 1.0]), 0.2)
    assert steady <= worst * (1 + 1e-6)
    assert worst <= r.paper <= r.rigorous
    # and the measured lower part: the sinusoid h(t) = h cos(w t) of case c, its steady amplitude of e
    w = 1.0
    amplitude = np.linalg.norm(np.linalg.solve(1j * w * np.eye(2) - a, [0.0, h]))
    assert amplitude <= worst


def test_inner_loop_bound_covers_its_steady_state():
    kp, kd, h, d_dot = np.full(3, 8.0), np.full(3, 0.8), 1.4142, 0.3
    r = cert.inner_loop_radius(kp, kd, B1, B2, h, d_dot)
    a = cert.closed_loop_matrix(8.0, 0.8, B1, B2)
    steady = np.linalg.norm(np.linalg.solve(a, -np.array([d_dot / 1.8, 0.0, h])))
    worst = (h * worst_case_error(a, np.array([0.0, 0.0, 1.0]), 4.0)
             + d_dot * worst_case_error(a, np.array([1 / 1.8, 0.0, 0.0]), 4.0))
    assert steady <= worst * (1 + 1e-6) <= r.paper <= r.rigorous
    # per-axis gains: the weakest axis decides
    weaker = cert.inner_loop_radius(np.array([8.0, 8.0, 2.0]), kd, B1, B2, h, d_dot)
    assert weaker.rigorous > r.rigorous


def axis_angle(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle / 2)], math.sin(angle / 2) * axis])


def lagging_attitude(k_q, w_ref, t_end=20.0, dt=0.01):
    """The reference turns about z at w_ref; the vehicle turns at omega_d = k_q sin(theta/2) exactly
    (omega_e = 0), so its lag theta obeys theta' = w_ref - k_q sin(theta / 2) (solved by scipy)."""
    t = np.arange(0.0, t_end, dt)
    sol = integrate.solve_ivp(lambda _, th: w_ref - k_q * np.sin(th / 2), (0, t_end), [0.0], t_eval=t,
                              rtol=1e-11, atol=1e-13)
    theta = sol.y[0]
    q_sp = np.array([axis_angle([0, 0, 1], w_ref * s) for s in t])
    q = np.array([axis_angle([0, 0, 1], w_ref * s - th) for s, th in zip(t, theta)])
    w = np.zeros((len(t), 3))
    w[:, 2] = k_q * np.sin(theta / 2)
    zeros = np.zeros((len(t), 3))
    flight = FlightData(time_s=t, pos_ned_m=zeros, quat=q, vel_ned_m_s=zeros, omega_frd_rad_s=w,
                        pos_sp_ned_m=zeros, vel_sp_ned_m_s=zeros, quat_sp=q_sp, omega_sp_frd_rad_s=w.copy())
    return flight, theta


def test_attitude_region_is_the_steady_lag_of_a_turning_reference():
    k_q, w_ref = 3.8, 0.5
    flight, theta = lagging_attitude(k_q, w_ref)
    c = cert.certify(flight, np.ones(len(flight), bool), AF, cert.Gains.from_params({"ATT_K_Q": k_q}))
    region = c["theorem_3_attitude"]
    steady_deg = math.degrees(2 * math.asin(w_ref / k_q))     # theta' = 0
    assert region["bound"] == pytest.approx(steady_deg, rel=1e-9)
    assert region["measured"] == pytest.approx(math.degrees(theta.max()), rel=1e-9)
    assert region["holds"] and region["measured"] > 0.99 * region["bound"]
    assert c["theorem_3_condition"]["holds"]


def test_attitude_gain_below_the_reference_rate_fails_the_condition():
    flight, _ = lagging_attitude(0.4, 0.5, t_end=5.0)
    c = cert.certify(flight, np.ones(len(flight), bool), AF, cert.Gains.from_params({"ATT_K_Q": 0.4}))
    assert c["theorem_3_condition"]["holds"] is False
    assert c["theorem_3_attitude"]["bound"] is None and c["theorem_3_attitude"]["holds"] is None
    assert cert.holds(c) is False


def test_position_ball_is_the_lag_behind_a_ramp():
    """v = v_d = k p_e exactly (v_e = 0) behind p_d = beta t: p_e(t) = beta / k (1 - exp(-k t))."""
    k, beta = 2.0, 1.5
    t = np.arange(0.0, 6.0, 0.02)
    pe = beta / k * (1 - np.exp(-k * t))
    p_sp = np.zeros((len(t), 3))
    p_sp[:, 0] = beta * t
    p = p_sp.copy()
    p[:, 0] -= pe
    v = np.zeros_like(p)
    v[:, 0] = k * pe
    level = np.tile([1.0, 0, 0, 0], (len(t), 1))
    flight = FlightData(time_s=t, pos_ned_m=p, quat=level, vel_ned_m_s=v, omega_frd_rad_s=np.zeros_like(p),
                        pos_sp_ned_m=p_sp, vel_sp_ned_m_s=v.copy(), quat_sp=level.copy(),
                        omega_sp_frd_rad_s=np.zeros_like(p))
    ball = cert.certify(flight, np.ones(len(t), bool), AF, cert.Gains.from_params({}))["theorem_4_position"]
    assert ball["bound"] == pytest.approx(beta / k, rel=1e-9)
    assert ball["measured"] == pytest.approx(pe.max(), rel=1e-12)
    assert ball["holds"]


def test_gains_come_from_the_registry_and_the_run():
    g = cert.Gains.from_params({"ATT_K_Q": 2.0, "ESO_F_B1": 100, "CTL_TYPE": 1, "VEL_KD_Y": 0.5})
    assert g.k_q == 2.0 and g.eso_f == (100.0, 30000.0) and not g.eso_pd
    np.testing.assert_array_equal(g.vel_kd, [0.8, 0.5, 0.8])
    np.testing.assert_array_equal(g.k, [2.0, 2.0, 2.0])


def test_reference_rate_of_a_constant_turn():
    t = np.arange(0.0, 1.0, 0.02)
    q = np.array([math3d.quat_from_euler(0.3 * s, 0.0, 0.0) for s in t])
    np.testing.assert_allclose(cert.reference_rate_rad_s(t, q), np.tile([0.3, 0.0, 0.0], (len(t) - 1, 1)),
                               atol=1e-12)


# --- a real run: case c's disturbances, shortened ------------------------------------------------------

SHORT_S = 8.0
WINDOW_S = (5.0, SHORT_S)


@pytest.fixture(scope="module")
def case_c():
    m = mission.load("mission/case_c.toml")
    run = dataclasses.replace(m.select(["eso"])[0], duration_s=SHORT_S,
                              evaluation=dataclasses.replace(m.runs[0].evaluation, window_s=WINDOW_S))
    rows, _, _ = simulate_run(run, AF)
    return run, rows


def test_case_c_stays_inside_every_bound(case_c, tmp_path):
    run, rows = case_c
    tlog.write_headless(tmp_path / "flight.tlog", rows, motor_max_rad_s=AF.motor_max_rad_s)
    a = results.analyse(tmp_path / "flight.tlog", tmp_path, evaluation=run.evaluation, plots=False,
                        info={"params": run.params}, flight=FlightData.from_out_rows(rows))
    written = json.loads((tmp_path / "metrics.json").read_text())
    assert written["run_info"]["metrics_source"] == "float64 rows"
    c = written["certificate"]
    assert written["certificate_holds"] is True
    for name in ("theorem_1_force_observer", "theorem_1_moment_observer", "theorem_2_velocity_loop",
                 "theorem_2_rate_loop", "theorem_3_condition", "theorem_3_attitude", "theorem_4_position"):
        assert c[name]["holds"] is True, (name, c[name])
    # the measured disturbance rate is eq. (55)'s: |d/dt F_delta| = m sqrt(2 cos^2 t + sin^2 t)
    t = np.linspace(*WINDOW_S, 100001)
    exact = AF.mass_kg * np.sqrt(2 * np.cos(t) ** 2 + np.sin(t) ** 2).max()
    assert c["theorem_1_force_observer"]["constants"]["h_max"] == pytest.approx(exact / AF.mass_kg, rel=2e-3)
    # the observer's disturbance error is the ramp error b1 h / b2 of a slowly varying rate: at most that
    assert c["theorem_1_force_observer"]["measured"] <= 1.05 * ramp_error(B1, B2, exact / AF.mass_kg)
    # the same from the log (float32) agrees
    from_log = results.analyse(tmp_path / "flight.tlog", tmp_path / "log", evaluation=run.evaluation, plots=False,
                               info={"params": run.params})
    assert from_log.metrics["certificate_holds"] is True
    assert a.metrics["certificate"]["theorem_4_position"]["measured"] == pytest.approx(
        from_log.metrics["certificate"]["theorem_4_position"]["measured"], rel=1e-3)


def test_a_disturbance_faster_than_assumed_fails_assumption_1(case_c):
    run, rows = case_c
    flight = FlightData.from_out_rows(rows)
    t = np.linspace(*WINDOW_S, 100001)
    actual = AF.mass_kg * np.sqrt(2 * np.cos(t) ** 2 + np.sin(t) ** 2).max()
    out = {}
    for factor in (1.01, 0.5):
        given = cert.DisturbanceBounds(force_rate_n_s=factor * actual)
        out[factor] = results.certificate_of(flight, run.evaluation, run.params, AF, given)
    assert out[1.01]["certificate_holds"] is True
    broken = out[0.5]["certificate"]
    assert broken["assumption_1_force_rate"]["holds"] is False
    assert broken["assumption_1_force_rate"]["measured"] == pytest.approx(actual, rel=2e-3)
    assert out[0.5]["certificate_holds"] is False
    failing = [name for name, e in broken.items() if e["holds"] is False]
    assert failing == ["assumption_1_force_rate"]
    assert broken["theorem_1_force_observer"]["constants"]["h_max_source"] == "given"


@pytest.mark.slow(10)   # seconds on an idle machine: make test-slow
def test_report_command_prints_the_verdict_and_animates(case_c, tmp_path):
    """The real ``tilt-gcs report`` on a log of the run: the certificate in metrics.json and the page,
    the GIF with --animate, and the broken assumption named when the given bound is too small."""
    run, rows = case_c
    tlog.write_headless(tmp_path / "flight.tlog", rows, motor_max_rad_s=AF.motor_max_rad_s)
    base = [sys.executable, "-m", "gcs.cli", "report", str(tmp_path / "flight.tlog"), "--no-plots"]
    ok = subprocess.run(base + ["--out", str(tmp_path / "ok"), "--animate"], capture_output=True, text=True,
                        timeout=300)
    assert ok.returncode == 0, ok.stderr
    assert "stability certificate: holds" in ok.stdout
    with Image.open(tmp_path / "ok" / "vehicle.gif") as im:
        assert im.n_frames > 1
    assert "vehicle.gif" in (tmp_path / "ok" / "report.html").read_text()
    assert json.loads((tmp_path / "ok" / "metrics.json").read_text())["certificate_holds"] is True
    bad = subprocess.run(base + ["--out", str(tmp_path / "bad"), "--force-rate-max", "0.1"], capture_output=True,
                         text=True, timeout=300)
    assert bad.returncode == 0, bad.stderr
    assert "stability certificate: FAILS (assumption_1_force_rate)" in bad.stdout
    wrong = subprocess.run(base + ["--out", str(tmp_path / "x"), "--force-rate-max", "nan"], capture_output=True,
                           text=True, timeout=300)
    assert wrong.returncode == 2 and "--force-rate-max must be a finite number >= 0" in wrong.stderr


def test_total_disturbance_is_what_the_plant_does_beyond_the_nominal_model():
    """xi_2, zeta_2 against the plant's own derivative (eqs. 5, 8) minus the ESO's model (18), (26),
    with a wrong mass and inertia, a tilted spinning body and part of the wrench lost to saturation."""
    rng = np.random.default_rng(3)
    n = 6
    gains = cert.Gains.from_params({"SIM_MASS_SCALE": 1.7, "SIM_J_SCALE": 0.6})
    m, j = AF.mass_kg, np.asarray(AF.inertia_kg_m2)
    q = np.array([axis_angle(rng.normal(size=3), rng.uniform(0.1, 1.0)) for _ in range(n)])
    w, f_req, m_req, lost_f, lost_m, d_f, d_m = (rng.normal(size=(n, 3)) for _ in range(7))
    f_req_ned = np.array([math3d.rotation_matrix(qk) @ f for qk, f in zip(q, f_req)])
    flight = FlightData(time_s=np.arange(n) * 0.02, pos_ned_m=np.zeros((n, 3)), quat=q, omega_frd_rad_s=w,
                        cmd_force_ned_n=f_req_ned, cmd_moment_frd_nm=m_req, lost_force_frd_n=lost_f,
                        lost_moment_frd_nm=lost_m, dist_force_ned_n=d_f, dist_moment_frd_nm=d_m)
    xi2, zeta2 = cert.total_disturbance(flight, AF, gains)
    for k in range(n):
        f_app, m_app = f_req[k] - lost_f[k], m_req[k] - lost_m[k]
        _, vdot, _, wdot = derivative(np.zeros(3), q[k], w[k], f_app, m_app, d_f[k], d_m[k],
                                      m * 1.7, tuple(j * 0.6), AF.gravity_m_s2)
        model_v = math3d.rotation_matrix(q[k]) @ f_app / m + [0.0, 0.0, AF.gravity_m_s2]
        np.testing.assert_allclose(xi2[k], np.array(vdot) - model_v, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(zeta2[k], np.array(wdot) - m_app / j, rtol=1e-12, atol=1e-12)


def test_a_foreign_log_without_the_channels_gets_what_it_can():
    t = np.arange(0.0, 1.0, 0.02)
    level = np.tile([1.0, 0.0, 0.0, 0.0], (len(t), 1))
    bare = FlightData(time_s=t, pos_ned_m=np.zeros((len(t), 3)), quat=level)
    assert cert.certify(bare, np.ones(len(t), bool), AF, cert.Gains.from_params()) == {}
    assert cert.holds({}) is None
    one = np.zeros(len(t), bool)
    one[3] = True   # a window of one sample: no rate, no crash
    assert cert.certify(bare, one, AF, cert.Gains.from_params()) == {}
    flight, _ = lagging_attitude(3.8, 0.5, t_end=1.0)
    assert cert.certify(flight, np.zeros(len(flight), bool), AF, cert.Gains.from_params()) == {}


def test_reference_steps_are_isolated_jumps():
    dt = 0.02
    t = np.arange(0.0, 2.0, dt)
    step = np.where(t >= 1.0, 0.17, 0.0)
    assert np.flatnonzero(cert.reference_steps(np.abs(np.diff(step)))).tolist() == [49]
    ramp = np.where(t >= 1.0, 0.5 * (t - 1.0), 0.0)            # the start of a ramp is no step
    assert not cert.reference_steps(np.abs(np.diff(ramp))).any()
    smooth = 0.3 * np.sin(2.0 * t)
    assert not cert.reference_steps(np.abs(np.diff(smooth))).any()
    stairs = 0.1 * np.floor(t / 0.05)                          # a 20 Hz target held in a 50 Hz log
    assert cert.reference_steps(np.abs(np.diff(stairs))).sum() == np.count_nonzero(np.diff(stairs))
    assert not cert.reference_steps(np.zeros(10)).any()


def roll_step_flight(roll_of_t):
    """Reference: level, then a 10 degree roll from t = 1 s (one sample to the next); the vehicle's roll
    roll_of_t(t) with omega_d logged equal to omega (eps_omega = 0)."""
    t = np.arange(0.0, 4.0, 0.02)
    roll_sp = np.where(t >= 1.0, math.radians(10.0), 0.0)
    roll = roll_of_t(t)
    q = np.array([axis_angle([1, 0, 0], r) for r in roll])
    q_sp = np.array([axis_angle([1, 0, 0], r) for r in roll_sp])
    w = np.zeros((len(t), 3))
    w[:, 0] = np.gradient(roll, t)
    zeros = np.zeros((len(t), 3))
    return FlightData(time_s=t, pos_ned_m=zeros, quat=q, vel_ned_m_s=zeros, omega_frd_rad_s=w, pos_sp_ned_m=zeros,
                      vel_sp_ned_m_s=zeros, quat_sp=q_sp, omega_sp_frd_rad_s=w.copy())


def test_a_step_of_the_reference_restarts_the_attitude_region():
    window = np.ones(200, bool)
    settling = roll_step_flight(lambda t: np.where(t >= 1.0, math.radians(10.0) * (1 - np.exp(-3 * (t - 1.0))), 0.0))
    c = cert.certify(settling, window, AF, cert.Gains.from_params())["theorem_3_attitude"]
    assert c["constants"]["reference_steps"] == 1 and c["constants"]["omega_ref_max"] == 0.0
    assert c["bound"] == pytest.approx(10.0, rel=1e-12) and c["holds"]
    # a log whose attitude runs away after the step while omega follows omega_d: not this controller
    away = roll_step_flight(lambda t: np.where(t >= 1.0, -math.radians(5.0) * (t - 1.0), 0.0))
    c = cert.certify(away, window, AF, cert.Gains.from_params())["theorem_3_attitude"]
    assert c["holds"] is False and c["measured"] > 20.0


# --- the total disturbance: the core's columns, and the reconstruction for older logs ------------------

CERT_RTOL, CERT_ATOL = 1e-9, 1e-12   # float64 rows: the two ways agree to round-off (measured: 2e-16 rel, 2e-13 abs)


@pytest.fixture(scope="module")
def case_d_j150():
    """Case d with 1.5 x the nominal inertia: the total moment disturbance is the inertia mismatch."""
    m = mission.load("mission/case_d.toml")
    run = m.select(["j150"])[0]
    rows, _, _ = simulate_run(run, AF)
    return run, rows


def without_totals(flight: FlightData) -> FlightData:
    """The flight as an older log gives it: no TDIST_F / TDIST_M channels."""
    return dataclasses.replace(flight, total_dist_force_ned_n=None, total_dist_moment_frd_nm=None)


@pytest.mark.parametrize("which", ["case_c", "case_d_j150"])
def test_the_cores_total_disturbance_gives_the_reconstructions_certificate(which, request):
    """Both estimate the same physical quantity (the plant's rates of change beyond the nominal model):
    on a paper case the certificate from the core's columns equals the one rebuilt from the log."""
    run, rows = request.getfixturevalue(which)
    flight = FlightData.from_out_rows(rows)
    given = cert.DisturbanceBounds(force_rate_n_s=1e3, moment_rate_nm_s=1e3)   # the assumption entries too
    kernel = results.certificate_of(flight, run.evaluation, run.params, AF, given)["certificate"]
    rebuilt = results.certificate_of(without_totals(flight), run.evaluation, run.params, AF, given)["certificate"]
    assert kernel.keys() == rebuilt.keys() and len(kernel) == 9
    for name in kernel:
        assert kernel[name]["holds"] == rebuilt[name]["holds"], name
        for key in ("bound", "measured"):
            assert kernel[name][key] == pytest.approx(rebuilt[name][key], rel=CERT_RTOL, abs=CERT_ATOL), (name, key)
    assert kernel["theorem_1_moment_observer"]["constants"]["total_disturbance_source"] == cert.KERNEL
    assert rebuilt["theorem_1_moment_observer"]["constants"]["total_disturbance_source"] == cert.RECONSTRUCTED
    gains = cert.Gains.from_params(run.params)
    _, zeta2 = cert.total_disturbance(flight, AF, gains)
    if which == "case_d_j150":   # not the external moment alone: the mismatch is most of it
        external = flight.dist_moment_frd_nm / np.asarray(AF.inertia_kg_m2)
        assert np.nanmax(np.abs(zeta2 - external)) > 0.5   # rad/s^2 (measured: 0.63)


def test_the_columns_are_what_the_certificate_takes_when_they_disagree_with_the_parts(case_c):
    """The core's columns win over the parts: shifted by a known offset, the measured observer error moves by it."""
    run, rows = case_c
    flight = FlightData.from_out_rows(rows)
    offset = np.array([0.0, 0.0, 0.7])   # N: a constant, so no rate changes
    shifted = dataclasses.replace(flight, total_dist_force_ned_n=flight.total_dist_force_ned_n + offset)
    ev = run.evaluation
    a = results.certificate_of(flight, ev, run.params, AF)["certificate"]["theorem_1_force_observer"]["measured"]
    b = results.certificate_of(shifted, ev, run.params, AF)["certificate"]["theorem_1_force_observer"]["measured"]
    assert b == pytest.approx(a + 0.7 / AF.mass_kg, abs=0.02)   # the error e_2 is (0, 0, ~0.07 / m) otherwise


def older_log(path, out):
    """``path`` without its TDIST_F / TDIST_M vectors: a log written before they were sent."""
    with tlog.TlogWriter(out) as w:
        for msg in tlog.read_messages(path):
            if msg.get_type() == "DEBUG_VECT" and msg.name.startswith("TDIST"):
                continue
            w.write(msg.get_msgbuf(), round(msg._timestamp * 1e6))
    return out


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_an_older_log_falls_back_to_the_reconstruction_and_the_report_says_so(case_c, tmp_path):
    run, rows = case_c
    new = tmp_path / "new.tlog"
    tlog.write_headless(new, rows, motor_max_rad_s=AF.motor_max_rad_s)
    old = older_log(new, tmp_path / "old.tlog")
    info = {"params": run.params}
    from_new = results.analyse(new, tmp_path / "n", evaluation=run.evaluation, plots=False, info=info)
    from_old = results.analyse(old, tmp_path / "o", evaluation=run.evaluation, plots=False, info=info)
    assert from_new.metrics["total_disturbance_source"] == cert.KERNEL
    assert from_old.metrics["total_disturbance_source"] == cert.RECONSTRUCTED
    assert from_old.flight.total_dist_force_ned_n is None
    for name, e in from_new.metrics["certificate"].items():   # float32 on the wire: the same to its precision
        assert e["measured"] == pytest.approx(from_old.metrics["certificate"][name]["measured"], rel=1e-3), name
    report = [sys.executable, "-m", "gcs.cli", "report", "--no-plots"]
    said = subprocess.run(report + [str(old), "--out", str(tmp_path / "r_old")], capture_output=True, text=True,
                          timeout=300)
    assert said.returncode == 0, said.stderr
    assert "note: this log has no TDIST_F / TDIST_M vectors" in said.stdout
    assert "<b>Note:</b> this log has no TDIST_F / TDIST_M vectors" in (tmp_path / "r_old" / "report.html").read_text()
    quiet = subprocess.run(report + [str(new), "--out", str(tmp_path / "r_new")], capture_output=True, text=True,
                           timeout=300)
    assert quiet.returncode == 0, quiet.stderr
    assert "TDIST" not in quiet.stdout and "Note:" not in (tmp_path / "r_new" / "report.html").read_text()


# --- the tight bounds: the discrete error dynamics ------------------------------------------------------

def test_impulse_response_of_a_first_order_recursion_is_geometric():
    """x_k+1 = a x_k + u_k: h_i = a^i, sum |h_i| = 1 / (1 - a) (the peak-to-peak gain, met by u = sign h)."""
    a = 0.9
    h = cert.impulse_response(np.array([[a]]), [1.0], [1.0])
    np.testing.assert_allclose(h[:50], a ** np.arange(50), rtol=1e-12)
    assert np.abs(h).sum() == pytest.approx(1.0 / (1.0 - a), rel=1e-12)
    assert cert.impulse_response(np.array([[1.0]]), [1.0], [1.0]) is None   # not Schur stable: no bound
    # the worst input of size 1 drives the output to the gain: simulate it
    x, u = 0.0, np.sign(h[::-1][-400:])
    for uk in u:
        x = a * x + uk
    assert x == pytest.approx(1.0 / (1.0 - a), rel=1e-12)
    # block weights: the largest |h_i| of each interval of L steps (padded by BLOCK_PAD each side)
    w = cert.block_weights(h, 10)
    assert w[0] == 1.0 and w[3] == pytest.approx(a ** (30 - cert.BLOCK_PAD), rel=1e-12)


@pytest.mark.parametrize("b1, b2, dt", [(B1, B2, 1e-3), (15.0, 75.0, 1e-3), (300.0, 30000.0, 2e-3)])
def test_the_discrete_observer_settles_at_the_ramp_error(b1, b2, dt):
    """A disturbance ramp d_k+1 - d_k = r: the recursion e_k+1 = Phi e_k + [0, 1] r settles at
    e_1 = r / (dt b2), e_2 = b1 r / (dt b2) (its fixed point), which is r times the sum of h_i (the DC
    gain): the continuous ramp error b1 h / b2 of the same rate h = r / dt."""
    phi = cert.discrete_observer(b1, b2, dt)
    h = cert.impulse_response(phi, [0.0, 1.0], [0.0, 1.0])
    assert h.sum() == pytest.approx(b1 / (dt * b2), rel=1e-9)
    assert np.abs(h).sum() >= h.sum() * (1 - 1e-12)
    e = np.zeros(2)
    for _ in range(len(h)):
        e = phi @ e + [0.0, 1.0]
    assert e[1] == pytest.approx(b1 / (dt * b2), rel=1e-9)


@pytest.mark.parametrize("which", ["case_c", "case_d_j150"])
def test_the_tight_bounds_hold_within_ten_times_what_the_run_did(which, request):
    """Theorems 1 and 2: the tight bound is above the measured error and within 10x of it, on case c's
    smooth disturbance and on case d's roll step at 1.5 J (the applied moment, and with it the total
    disturbance, jumps in one control step: the log's 50 Hz changes bound it, a rate would not)."""
    run, rows = request.getfixturevalue(which)
    c = results.certificate_of(FlightData.from_out_rows(rows), run.evaluation, run.params, AF)["certificate"]
    judged = [name for name in c if name.startswith(("theorem_1", "theorem_2"))]
    assert len(judged) == 4
    for name in judged:
        e = c[name]
        assert e["tight_holds"] is True and e["holds"] is True, (name, e)
        assert e["measured"] <= e["tight_bound"] <= 10.0 * e["measured"], (name, e["tight_bound"], e["measured"])
        assert e["tight_bound"] < 1e-3 * e["bound"]   # the theorem's is loose by more than three orders


def test_the_tight_bound_is_none_for_an_unstable_observer():
    changes = np.ones(10)
    assert cert.tight_observer_bound(-1.0, 5.0, 1e-3, 20, changes, np.zeros(10), np.ones(10, bool)) is None
