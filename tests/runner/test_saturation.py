"""Case c with the motors limited to 600 rad/s (mission/case_c_saturated.toml), headless.

Measured (window 5-20 s, every sample): ESO-PD behind the constrained allocation 1.5 mm and 0.65 deg
(as with the paper's 1300 rad/s); behind the pseudo-inverse with per-rotor clipping 3.08 m and
179 deg (it tumbles). The PID: 0.50 m / 14.1 deg constrained, 0.28 m / 14.1 deg linear (its integrals
hold while the constrained allocation saturates the start-up; see tests/control/test_antiwindup.py)."""

import pytest

from tiltsitl import runner
from tiltsitl.reference import mission


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    m = mission.load("mission/case_c_saturated.toml")
    out = tmp_path_factory.mktemp("saturated")
    return {r.name: r.metrics for r in runner.execute(m, out, plots=False, progress=None)}


def test_the_mission_flies_the_600_rad_s_airframe(results):
    for m in results.values():
        assert m["motor_speed_max_rad_s"] <= 600.0 * (1 + 1e-6)


def test_eso_pd_holds_with_the_constrained_allocation(results):
    m = results["eso_constrained"]
    assert m["window_s"][0] == 5.0
    assert m["position_max_m"] <= 0.005
    assert m["attitude_max_deg"] <= 1.0
    assert m["saturated_fraction"] == 0.0  # the saturation is the start-up's


def test_eso_pd_tumbles_with_per_rotor_clipping(results):
    m = results["eso_linear"]
    assert m["position_max_m"] > 1.0 and m["attitude_max_deg"] > 90.0


def test_pid_survives_either_way_and_keeps_its_offset(results):
    for run in ("pid_constrained", "pid_linear"):
        m = results[run]
        assert m["position_max_m"] < 1.0 and m["attitude_max_deg"] < 20.0
        assert m["attitude_max_deg"] > 10 * results["eso_constrained"]["attitude_max_deg"]
