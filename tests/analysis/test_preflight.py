"""The pre-flight check against independent facts: the rigid-body inverse of a circle (centripetal force
m r w^2) and of case c's hover (the weight and eq. 55), the core's own saturation on the step it warns of,
and the runner's warning."""

import io
import json
import math

import numpy as np

from tiltsitl import core, runner
from tiltsitl.analysis import preflight
from tiltsitl.base.layout import OUT
from tiltsitl.reference import mission


def test_the_circles_wanted_force_is_the_weight_and_the_centripetal_force():
    m = mission.load("mission/case_a.toml")
    run, af = m.runs[0], m.airframe
    t = np.linspace(6.0, 40.0, 50)
    F, M, _ = preflight.reference_wrench(run, af, t)
    w = 2 * math.pi / 20.0
    np.testing.assert_allclose(np.linalg.norm(F[:, :2], axis=1), af.mass_kg * 5.0 * w * w, rtol=1e-12)
    np.testing.assert_allclose(F[:, 2], -af.mass_kg * af.gravity_m_s2, rtol=1e-12)
    np.testing.assert_allclose(M, 0.0, atol=1e-15)


def test_case_c_wants_the_weight_less_the_disturbance_of_eq_55():
    m = mission.load("mission/case_c.toml")
    run, af = m.runs[0], m.airframe
    t = np.array([0.5, 3.0, 7.25])
    F, M, q = preflight.reference_wrench(run, af, t)
    mass = af.mass_kg
    expected = -mass * np.stack([np.sin(t) + 2, np.cos(t) + 2, np.sin(t) + 2 + af.gravity_m_s2], axis=1)
    np.testing.assert_allclose(F, expected, rtol=1e-12)
    np.testing.assert_allclose(M, -np.stack([0.3 * np.sin(0.5 * t) + 0.6, 0.3 * np.cos(0.5 * t) + 0.6,
                                             0.3 * np.sin(t) + 0.6], axis=1), rtol=1e-12)
    assert preflight.check(run, af) == []   # at 1300 rad/s everything fits, the start-up too


def test_case_c_at_600_rad_s_is_short_at_its_start_where_the_core_saturates():
    m = mission.load("mission/case_c_saturated.toml")
    run, af = m.select(["eso_linear"])[0], m.airframe
    short = preflight.check(run, af)
    assert len(short) == 1
    s = short[0]
    assert s.kind == "step" and s.time_s == 0.0 and 0.4 < s.scale < 0.7 and s.shortfall_force_n > 10.0
    assert "t = 0.000 s" in s.text() and "short by" in s.text()
    # the core's own first step: the same wanted force, and its allocation loses part of it
    fleet = core.Fleet.create(af, run.params, pos_ned_m=run.initial.pos_ned_m, quat=run.initial.quat)
    rate = 1000.0
    log = fleet.advance(0.002, run.setpoints(np.array([0.0, 0.001])), sp_t0=0.0, sp_dt=1 / rate, log_hz=rate)[0]
    np.testing.assert_allclose(log[0, OUT["cmd_force_ned_n"]], s.force_ned_n, rtol=1e-12)
    assert log[0, OUT.saturated] == 1.0 and np.linalg.norm(log[0, OUT["lost_force_frd_n"]]) > 10.0
    # the reference itself fits: flown perfectly, 600 rad/s would do (at most 549 rad/s once settled)
    assert all(x.kind == "step" for x in short)


def test_a_later_step_starts_from_rest_on_the_reference_with_the_observers_converged():
    """Case d's roll step at t = 1 s from a hover: the wanted force is the weight (no disturbance), the
    moment the attitude loop's answer to 10 degrees."""
    m = mission.load("mission/case_d.toml")
    run, af = m.runs[0], m.airframe
    assert preflight.jump_times(run) == [1.0]
    F, M, q = preflight.step_wrench(run, af, 1.0)
    np.testing.assert_allclose(F, [0.0, 0.0, -af.mass_kg * af.gravity_m_s2], atol=1e-9)
    assert M[0] > 0.0 and abs(M[1]) < 1e-9 and abs(M[2]) < 1e-9
    np.testing.assert_allclose(q, [1.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_the_runner_warns_before_the_run_and_keeps_it_in_metrics(tmp_path):
    m = mission.load("mission/case_c_saturated.toml")
    said = io.StringIO()
    (res,) = runner.execute(m, tmp_path, plots=False, only=["eso_constrained"], progress=said)
    text = said.getvalue()
    assert "warning: case_c_saturated/eso_constrained: more than the rotors can make: t = 0.000 s" in text
    assert text.index("warning") < text.index("simulating")
    info = json.loads((res.out_dir / "metrics.json").read_text())["run_info"]
    assert info["preflight"][0]["kind"] == "step" and info["preflight"][0]["time_s"] == 0.0
    assert res.metrics["position_max_m"] < 0.005   # and the default allocation flies it anyway


def test_the_figure_is_written(tmp_path):
    from tiltsitl.analysis import wrench_figure

    m = mission.load("mission/case_d.toml")
    path = wrench_figure.plot_wrench_set(m.runs[:1], m.airframe, tmp_path / "w.png", m.name)
    assert path.stat().st_size > 10_000
