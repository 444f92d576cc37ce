"""The paper's simulation cases, headless, against the numbers the issue asks for and closed forms."""

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from tiltsitl import runner
from tiltsitl.analysis import metrics as metrics_mod
from tiltsitl.reference import mission
from tiltsitl.reference.evaluation import Evaluation

MISSION_DIR = Path(__file__).resolve().parents[2] / "mission"


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    res = {}
    for name in ("case_a", "case_c", "case_d"):
        for r in runner.execute(mission.load(MISSION_DIR / f"{name}.toml"), out / name, plots=False, progress=None):
            res[f"{name}/{r.name}"] = r
    return res


def strict(flight, start_s):
    """Every-sample errors after start_s (m, deg)."""
    m = metrics_mod.compute(flight, Evaluation(window_s=(start_s, None), settle_on="none"))
    return m["position_max_m"], m["attitude_max_deg"]


def test_case_c_eso_holds_to_a_centimetre_and_a_degree(results):
    pos, att = strict(results["case_c/eso"].flight, 5.0)
    assert pos < 0.01 and att < 1.0


def test_case_c_pid_is_at_least_five_times_worse(results):
    pos_e, att_e = strict(results["case_c/eso"].flight, 5.0)
    pos_p, att_p = strict(results["case_c/pid"].flight, 5.0)
    assert pos_p > 5 * pos_e and att_p > 5 * att_e


def circle_lag_m(k, kp, kd, radius_m, omega_rad_s, feed_forward):
    """Steady tracking error of the linear cascade on a circle: |E(j w)| r, with the inner loop
    G(s) = (kd s + kp) / ((1 + kd) s + kp) (eq. 16 with 21) and v_d = k p_e [+ s p_d] (eq. 15)."""
    s = 1j * omega_rad_s
    G = (kd * s + kp) / ((1 + kd) * s + kp)
    E = (s - G * s if feed_forward else s) / (s + k * G)
    return abs(E) * radius_m


def test_case_a_lags_as_its_closed_loop_predicts(results):
    lag = circle_lag_m(2.0, 8.0, 0.8, 5.0, math.pi / 10, False)
    assert lag == pytest.approx(0.782, abs=0.001)
    m = results["case_a/paper"].metrics
    assert m["position_rms_m"] == pytest.approx(lag, rel=0.005)
    assert m["position_max_m"] == pytest.approx(lag, rel=0.005)
    assert m["attitude_max_deg"] < 1.0


def test_case_a_feedforward_within_5cm(results):
    m = results["case_a/feedforward"].metrics
    assert m["window_s"][0] >= 25.0  # after the first lap
    assert m["position_max_m"] < 0.05
    assert m["position_max_m"] == pytest.approx(circle_lag_m(2.0, 8.0, 0.8, 5.0, math.pi / 10, True), rel=0.05)


def test_case_d_settling_times_within_10_percent(results):
    t = [results[f"case_d/{r}"].metrics["settling_time_s"] for r in ("j050", "j100", "j150")]
    assert all(x is not None for x in t)
    assert max(t) <= 1.1 * min(t)


def test_metrics_json_written(results):
    m = json.loads((results["case_c/eso"].out_dir / "metrics.json").read_text())
    for key in ("position_rms_m", "position_max_m", "attitude_rms_deg", "attitude_max_deg",
                "final_position_error_m", "final_attitude_error_deg", "settling_time_s", "overshoot_pct",
                "motor_speed_max_rad_s", "tilt_max_deg", "saturated_fraction", "window_s"):
        assert key in m
    assert m["total_disturbance_source"] == "kernel"   # the float64 rows carry the core's total disturbance
    assert (results["case_c/eso"].out_dir / "flight.tlog").stat().st_size > 100_000


@pytest.mark.slow(8)   # seconds on an idle machine: make test-slow
def test_simulate_cli_writes_figures_and_names_a_typo(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text((MISSION_DIR / "case_d.toml").read_text().replace("duration_s = 6.0", "duraton_s = 6.0"))
    p = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "simulate", str(bad), "--out", str(tmp_path / "o")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2
    assert "bad.toml" in p.stderr and "duraton_s" in p.stderr
    p = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "simulate", str(MISSION_DIR / "case_d.toml"), "--run", "j100",
                        "--out", str(tmp_path / "d")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    pngs = list((tmp_path / "d" / "j100").glob("*.png"))
    assert len(pngs) >= 5
    assert "j100" in p.stdout
