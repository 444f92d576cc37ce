"""The sweep's in-flight metrics are those of ``tiltsitl.analysis.metrics.compute`` on the whole log, to the bit."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from tiltsitl.analysis import flightlog, metrics
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.reference import mission
from tiltsitl.reference.evaluation import Evaluation
from tiltsitl.sweep import batch as sweep
from tiltsitl.sweep import inflight

# case c in short: from rest to 3 m with roll 10 / pitch 15 / yaw 20 deg under the paper's disturbances
SHORT_C = """\
name = "short_c"
duration_s = 2.5
[params]
SIM_DIST_TYPE = 1
[trajectory]
kind = "step"
position_ned_m = [0.0, 0.0, -3.0]
attitude_deg = [10.0, 15.0, 20.0]
step_time_s = 0.0
[evaluation]
window_s = [{window}]
settle_on = "{settle_on}"
settle_band = {band}
step_time_s = {step}
[[run]]
name = "eso"
params = {{ CTL_TYPE = 0, CTL_RATE_HZ = {rate} }}
"""

# (evaluation window, settle_on, band, step time, control rate): the window after the step (case c), the
# step inside a longer window, each way of choosing the settled quantity, a band too tight to settle in
# 2.5 s, and a control rate that is not a multiple of the log's 50 Hz (the core's calls then end off-sample)
CASES = [
    ("1.0, 2.5", "auto", 0.02, 0.0, 1000.0),
    ("0.0, 2.5", "position", 0.05, 0.0, 1000.0),
    ("0.3, 2.0", "attitude", 0.02, 0.2, 333.0),
    ("0.0, 2.5", "attitude", 1e-6, 0.0, 500.0),
    ("0.5, 2.5", "none", 0.02, 0.0, 1000.0),
]
# vehicles that differ: nominal, light and heavy inertia, a failed motor under three times the mass (the
# allocation saturates in the climb), a slow observer
VARIED = [{}, {"SIM_J_SCALE": 0.5}, {"SIM_J_SCALE": 2.5, "SIM_MASS_SCALE": 1.3},
          {"SIM_MOT_FAIL": 1, "SIM_MASS_SCALE": 3.0},
          {"ESO_M_B1": 60.0, "ESO_F_B1": 40.0}]


def _run(tmp_path: Path, window: str, settle_on: str, band: float, step: float, rate: float) -> mission.Run:
    path = tmp_path / "short_c.toml"
    path.write_text(SHORT_C.format(window=window, settle_on=settle_on, band=band, step=step, rate=rate))
    (run,) = mission.load(path).runs
    return run


def _fly(run: mission.Run) -> tuple[list[str], inflight.InFlight, np.ndarray]:
    vehicles = [sweep.Vehicle(i, run, v) for i, v in enumerate(VARIED)]
    logs = []
    _, outcomes, acc = sweep.fly(airframe.load(), vehicles, on_slice=lambda log: logs.append(log.copy()))
    return outcomes, acc, np.concatenate(logs, axis=1)


def _same(a, b) -> bool:
    """Equal to the bit (NaN equal to NaN), recursively through lists."""
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        return (math.isnan(a) and math.isnan(b)) or a == b
    return a == b and type(a) is type(b)


@pytest.mark.parametrize("case", CASES, ids=[f"{c[1]}-{c[4]:g}Hz-window{c[0]}" for c in CASES])
def test_in_flight_metrics_equal_compute_on_the_whole_log_bit_for_bit(tmp_path, case):
    run = _run(tmp_path, *case)
    outcomes, acc, log = _fly(run)
    assert log.shape[1] == len(acc.schedule.time_s)
    for k in range(len(VARIED)):
        want = metrics.compute(flightlog.FlightData.from_out_rows(log[k]), run.evaluation)
        got = acc.metrics_of(k)
        assert list(got) == list(want) == list(inflight.METRIC_KEYS)
        for key in want:
            assert _same(got[key], want[key]), (case, VARIED[k], key, got[key], want[key])
    # the cases reach what they are there for: settling found, never found, and saturation
    settle = [acc.metrics_of(k)["settling_time_s"] for k in range(len(VARIED))]
    if case[1] in ("auto", "position"):
        assert settle[0] is not None and settle[0] > 0  # the nominal vehicle settles
    if case[2] == 1e-6:
        assert all(s is None for s in settle)
    if case[1] == "none":
        assert all(acc.metrics_of(k)["settle_on"] is None for k in range(len(VARIED)))
    if case[0].startswith("0.0"):
        assert acc.metrics_of(3)["saturated_fraction"] > 0.0


def test_the_schedule_is_the_cores_clock_and_reference():
    """call_times against the times the core logs, and logged_reference against its setpoint row:
    checked inside InFlight.fold too; here for a rate whose calls end between log samples."""
    run = mission.Run  # noqa: F841  (the type; the runs come from the files below)
    root = Path(__file__).resolve().parents[2] / "mission"
    (case_d,) = [r for r in mission.load(root / "sweep_inertia.toml").runs]
    run = dataclasses.replace(case_d, duration_s=1.3, params={**case_d.params, "CTL_RATE_HZ": 333.0})
    rate = 333.0
    durations = sweep.slices(int(round(run.duration_s * rate)), rate)
    times = inflight.call_times(durations, rate, sweep.LOG_HZ)
    vehicles = [sweep.Vehicle(0, run, {})]
    logs = []
    sweep.fly(airframe.load(), vehicles, on_slice=lambda log: logs.append(log.copy()))
    assert [lg.shape[1] for lg in logs] == [len(t) for t in times]
    for lg, t in zip(logs, times):
        assert np.array_equal(lg[0, :, OUT.time_s], t)
    # 333 Hz logs every 7th step (47.6 Hz): about 1.3 s * 47.6 samples
    assert abs(sum(len(t) for t in times) - 1.3 * 333.0 / 7) < len(durations) + 1


def test_a_window_without_samples_is_the_error_of_compute():
    ev = Evaluation(window_s=(5.0, 6.0))
    with pytest.raises(ValueError, match="holds no sample"):
        inflight.Schedule.of(ev, np.linspace(0.0, 1.0, 51), np.zeros((1, 22)), 0.001)
