"""The sensors through the compiled core (tiltsitl/plant/sensors.py): the gyroscope's noise has the
datasheet's density, the presets are what docs/sensors.md says, and bad sensor settings are refused naming
the parameter, from Python, from a mission file (exit 2) and over PARAM_SET."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from tiltsitl import cli, core
from tiltsitl.base import airframe
from tiltsitl.base.exitcodes import EXIT_USAGE
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import ROW, ParamError
from tiltsitl.plant import sensors
from tiltsitl.sitl.protocol.params import ParamStore

AF = airframe.load()
MISSION_DIR = Path(__file__).resolve().parents[2] / "mission"


def test_gyro_reading_in_the_core_has_the_datasheet_density():
    """Standing still (disarmed, on the ground) on the GNSS preset with the turn-on bias off: the rate the
    controllers see is the gyroscope's white noise, whose Welch PSD is the ICM-42688-P's 2.8 mdps/sqrt(Hz)
    squared (mean over the bins within 3 %), and the estimate drifts from no bias."""
    f = core.Fleet.create(AF, {"SIM_SENS_PRESET": 2, "SIM_GYR_BIAS": 0.0, "SIM_SENS_SEED": 2})
    f.row[0, ROW.armed] = 0.0
    log = f.advance(30.0, core.hold_setpoint(), log_hz=1000.0)[0]
    rate = log[:, OUT["est_omega_frd_rad_s"]]
    assert np.all(log[:, OUT["omega_frd_rad_s"]] == 0.0)
    density = math.radians(0.0028)
    for axis in range(3):
        _, psd = signal.welch(rate[:, axis], fs=1000.0, nperseg=1024)
        assert psd[1:-1].mean() == pytest.approx(density**2, rel=0.03)


def test_the_presets_are_the_documented_values():
    rad = math.pi / 180.0
    mocap, gnss = sensors.PRESETS[sensors.SENS_MOCAP], sensors.PRESETS[sensors.SENS_GNSS]
    for p in (mocap, gnss):
        assert p[:4] == pytest.approx((0.0028 * rad, 0.5 * rad, 70e-6 * 9.80665, 0.02 * 9.80665))
    assert mocap[4:7] == pytest.approx((2e-5, 0.005 * rad, 0.004))
    assert gnss[4:7] == pytest.approx((0.01 * math.sqrt(0.1), 0.1 * rad, 0.110))
    row = core.parameter_row(AF, {"SIM_SENS_PRESET": 2, "SIM_POS_DELAY": 0.02})
    assert sensors.delay_steps(row) == 20    # an override wins over the preset
    assert sensors.delay_steps(core.parameter_row(AF, {"SIM_SENS_PRESET": 2})) == 110
    assert sensors.delay_steps(core.parameter_row(AF, {"SIM_POS_DELAY": 0.02})) == 0   # sensors off


def test_the_delay_buffer_costs_nothing_without_delay():
    f = core.Fleet.create(AF, {}, n=64)
    f.advance(0.01, core.hold_setpoint())
    assert f.buf.size == 0
    f.row[:, ROW.SIM_SENS_PRESET] = 1
    f.advance(0.01, core.hold_setpoint())
    assert f.buf.shape == (64, 4, sensors.BUF.size)


@pytest.mark.parametrize("params, message", [
    ({"SIM_POS_ND": -0.5}, "SIM_POS_ND: -0.5 is out of range"),
    ({"SIM_GYR_BIAS": float("nan")}, "SIM_GYR_BIAS: value must be finite"),
    ({"SIM_ACC_ND": 11.0}, "SIM_ACC_ND: 11 is out of range"),
    ({"SIM_SENS_PRESET": 1, "SIM_POS_DELAY": 0.4, "CTL_RATE_HZ": 5000.0}, "SIM_POS_DELAY: 0.4 s is 2000 control steps"),
    ({"SIM_SENS_PRESET": 1, "EST_POS_W": 800.0}, "EST_POS_W: 800 rad/s corrects 1.13"),
    ({"SIM_SENS_PRESET": 2, "EST_ATT_W": 1000.0}, "EST_ATT_W: 1000 rad/s corrects 1 of the error"),
])
def test_bad_sensor_settings_are_refused_naming_the_parameter(params, message):
    with pytest.raises(ParamError, match=message.replace("(", r"\(")):
        core.parameter_row(AF, params)


def test_a_mission_with_a_delay_longer_than_the_buffer_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text((MISSION_DIR / "case_c_sensors.toml").read_text().replace(
        "SIM_DIST_TYPE = 1", "SIM_DIST_TYPE = 1\nSIM_POS_DELAY = 0.5\nCTL_RATE_HZ = 4000.0"))
    assert cli.main(["simulate", str(bad), "--run", "eso_gnss", "--out", str(tmp_path / "o")]) == EXIT_USAGE
    assert "SIM_POS_DELAY: 0.5 s is 2000 control steps" in capsys.readouterr().err


def test_param_set_refuses_a_gain_the_estimator_cannot_take_and_changes_nothing():
    row = core.parameter_row(AF, {"SIM_SENS_PRESET": 1})
    store = ParamStore(row)
    with pytest.raises(ParamError, match="EST_ATT_W"):
        store.set("EST_ATT_W", 2000.0)
    assert store.get("EST_ATT_W") == -1.0
    store.set("EST_ATT_W", 50.0)
    assert store.get("EST_ATT_W") == 50.0


def _noisy_fleet_run(pieces: int) -> np.ndarray:
    """The log of 10 vehicles on the GNSS preset (its 110-step delay too), in ``pieces`` equal calls."""
    fleet = core.Fleet.create(AF, [{"SIM_SENS_PRESET": 2, "SIM_SENS_SEED": 4, "SIM_DIST_TYPE": 1}] * 10,
                              pos_ned_m=(0.0, 0.0, -3.0))
    logs = [fleet.advance(0.6 / pieces, core.hold_setpoint((0.0, 0.0, -3.0)), log_hz=100.0) for _ in range(pieces)]
    return np.concatenate(logs, axis=1)


def test_noise_is_the_same_whatever_the_threads_and_the_calls(monkeypatch):
    """Vehicle i's noise depends on (seed, i, step) alone: the parallel and serial drivers give the same
    bits, three calls instead of one (the delay buffer carried across them) the same to 1e-9; vehicles
    differ."""
    monkeypatch.setattr(core, "PARALLEL_MIN_VEHICLES", 1)
    parallel = _noisy_fleet_run(1)
    monkeypatch.setattr(core, "PARALLEL_MIN_VEHICLES", math.inf)
    np.testing.assert_array_equal(_noisy_fleet_run(1), parallel)
    # pieces: the times t0 + k dt round differently (as without sensors, tests/core/test_batch.py); the
    # noise does not, its counter is round(t * rate)
    np.testing.assert_allclose(_noisy_fleet_run(3), parallel, rtol=0.0, atol=1e-9)
    est = parallel[..., OUT["est_pos_ned_m"]]
    assert not np.array_equal(est[0], est[1])
