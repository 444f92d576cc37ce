"""Metrics against closed forms: first- and second-order step responses, constant errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from tiltsitl.analysis import metrics
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import math3d
from tiltsitl.reference.evaluation import Evaluation

DT = 1e-3
T_END = 15.0
STEP_M = 3.0
LEVEL = (1.0, 0.0, 0.0, 0.0)


def flight(z_m=None, roll_rad=None, z_sp=-STEP_M, roll_sp=0.0, **channels) -> FlightData:
    """A flight on a 1 kHz time base: z (and roll) responses against constant references."""
    t = np.arange(0.0, T_END, DT)
    pos = np.zeros((len(t), 3))
    pos[:, 2] = 0.0 if z_m is None else z_m(t)
    roll = np.zeros_like(t) if roll_rad is None else roll_rad(t)
    quat = np.array([math3d.quat_from_euler(r, 0.0, 0.0) for r in roll])
    pos_sp = np.tile([0.0, 0.0, z_sp], (len(t), 1))
    quat_sp = np.tile(math3d.quat_from_euler(roll_sp, 0.0, 0.0), (len(t), 1))
    return FlightData(time_s=t, pos_ned_m=pos, quat=quat, pos_sp_ned_m=pos_sp, quat_sp=quat_sp, **channels)


def first_order(tau, size):
    return lambda t: size * (1.0 - np.exp(-t / tau))


def second_order(zeta, wn, size):
    wd = wn * math.sqrt(1 - zeta ** 2)
    return lambda t: size * (1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t)))


@pytest.mark.parametrize("tau, band", [(0.5, 0.02), (1.2, 0.05)])
def test_first_order_settling_time(tau, band):
    m = metrics.compute(flight(first_order(tau, -STEP_M)), Evaluation(settle_band=band))
    assert m["settle_on"] == "position"
    assert m["settling_time_s"] == pytest.approx(tau * math.log(1 / band), abs=1e-5)
    assert m["overshoot_pct"] == 0.0
    assert m["position_max_m"] == pytest.approx(STEP_M)


def test_settling_counts_from_the_step_time():
    step_at = 2.0
    z = lambda t: np.where(t < step_at, 0.0, first_order(0.5, -STEP_M)(t - step_at))  # noqa: E731
    f = flight(z)
    f.pos_sp_ned_m[f.time_s < step_at, 2] = 0.0
    m = metrics.compute(f, Evaluation(step_time_s=step_at))
    assert m["settling_time_s"] == pytest.approx(0.5 * math.log(50), abs=1e-5)


@pytest.mark.parametrize("zeta", [0.2, 0.5, 0.7])
def test_second_order_overshoot(zeta):
    m = metrics.compute(flight(second_order(zeta, 3.0, -STEP_M)), Evaluation())
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert m["overshoot_pct"] == pytest.approx(expected, rel=1e-4)


def test_attitude_step_settles_on_attitude():
    step = math.radians(10)
    m = metrics.compute(flight(roll_rad=first_order(0.3, step), z_sp=0.0, roll_sp=step), Evaluation())
    assert m["settle_on"] == "attitude"
    assert m["settling_time_s"] == pytest.approx(0.3 * math.log(50), abs=1e-4)
    m = metrics.compute(flight(roll_rad=second_order(0.4, 4.0, step), z_sp=0.0, roll_sp=step), Evaluation())
    assert m["overshoot_pct"] == pytest.approx(100 * math.exp(-0.4 * math.pi / math.sqrt(1 - 0.16)), rel=1e-3)
    assert m["attitude_max_deg"] == pytest.approx(10.0)


def test_auto_picks_the_relatively_larger_step():
    both = flight(first_order(0.5, -STEP_M), first_order(0.3, math.radians(10)), roll_sp=math.radians(10))
    assert metrics.compute(both, Evaluation())["settle_on"] == "position"  # 3 m against 1 x 10 degrees
    small = flight(first_order(0.5, -0.5), first_order(0.3, math.radians(20)), z_sp=-0.5, roll_sp=math.radians(20))
    assert metrics.compute(small, Evaluation())["settle_on"] == "attitude"


def test_never_settles_is_none():
    z = lambda t: -STEP_M + 0.5 * np.sin(2 * t)  # noqa: E731
    m = metrics.compute(flight(z), Evaluation())
    assert m["settling_time_s"] is None
    assert json.loads(json.dumps(m))["settling_time_s"] is None


def test_no_step_no_settling():
    m = metrics.compute(flight(lambda t: np.full_like(t, -STEP_M)), Evaluation())
    assert m["settling_time_s"] is None and m["overshoot_pct"] is None
    assert metrics.compute(flight(first_order(0.5, -STEP_M)), Evaluation(settle_on="none"))["settling_time_s"] is None


def test_constant_errors_have_known_rms():
    offset = 0.1
    angle = math.radians(5)
    f = flight(lambda t: np.full_like(t, -STEP_M + offset), lambda t: np.full_like(t, angle))
    m = metrics.compute(f, Evaluation(settle_on="none"))
    assert m["position_rms_m"] == pytest.approx(offset)
    assert m["position_max_m"] == pytest.approx(offset)
    assert m["final_position_error_m"] == pytest.approx(offset)
    assert m["attitude_rms_deg"] == pytest.approx(5.0)
    assert m["final_attitude_error_deg"] == pytest.approx(5.0)


def test_rms_of_two_levels_and_the_window():
    # error 0.1 m in the first half, 0.3 m in the second: RMS sqrt((0.01 + 0.09) / 2)
    f = flight(lambda t: -STEP_M + np.where(t < T_END / 2, 0.1, 0.3))
    m = metrics.compute(f, Evaluation(settle_on="none"))
    assert m["position_rms_m"] == pytest.approx(math.sqrt(0.05), rel=1e-3)
    w = metrics.compute(f, Evaluation(window_s=(T_END / 2 + 1, None), settle_on="none"))
    assert w["position_rms_m"] == pytest.approx(0.3) and w["window_s"][0] == pytest.approx(T_END / 2 + 1)


def test_untracked_samples_do_not_count():
    f = flight(lambda t: np.full_like(t, -STEP_M + 0.2))
    f.pos_sp_ned_m[: len(f) // 2] = np.nan
    f.pos_ned_m[: len(f) // 2] = 100.0
    assert metrics.compute(f, Evaluation(settle_on="none"))["position_max_m"] == pytest.approx(0.2)


def test_actuator_metrics_and_json():
    n = int(T_END / DT)
    motors = np.tile([400.0, 410.0, 420.0, 430.0], (n, 1))
    motors[n // 3, 2] = 900.0
    tilts = np.zeros((n, 4))
    tilts[10, 1] = -math.radians(50)
    lost = np.zeros((n, 3))
    lost[: n // 4, 0] = 0.5  # a quarter of the samples lose force to saturation
    cmd = np.tile([0.0, 0.0, -22.3], (n, 1))
    f = flight(first_order(0.5, -STEP_M), motor_rad_s=motors, tilt_rad=tilts, lost_force_frd_n=lost,
               lost_moment_frd_nm=np.zeros((n, 3)), cmd_force_ned_n=cmd, cmd_moment_frd_nm=np.zeros((n, 3)))
    m = metrics.compute(f, Evaluation())
    assert m["motor_speed_max_rad_s"] == 900.0
    assert m["tilt_max_deg"] == pytest.approx(50.0)
    assert m["saturated_fraction"] == pytest.approx(0.25, abs=1 / n)
    json.dumps(m, allow_nan=False)
    assert set(m) >= {"position_rms_m", "position_max_m", "attitude_rms_deg", "attitude_max_deg",
                      "final_position_error_m", "final_attitude_error_deg", "settling_time_s", "overshoot_pct",
                      "motor_speed_max_rad_s", "tilt_max_deg", "saturated_fraction", "window_s"}


def test_bad_inputs():
    with pytest.raises(ValueError, match="holds no sample"):
        metrics.compute(flight(), Evaluation(window_s=(100.0, None)))
    with pytest.raises(ValueError, match="settle_on"):
        metrics.compute(flight(first_order(0.5, -STEP_M)), Evaluation(settle_on="speed"))
