"""A swarm of 100 uses a setpoint within 2 control periods of its arrival, on the vehicles' own clocks
(the bench's measurement, ``bench.swarm_figures.latency_trial``: the echo of the target every control
period; a loaded machine slows the swarm down but cannot lengthen the figure)."""

from __future__ import annotations

import pytest

from bench.sitl_figures import TARGET_LATENCY_PERIODS
from bench.swarm_figures import latency_trial

COUNT = 100
MEASURED = [0, 33, 66, 99]      # vehicles (0-based) spread over the swarm, the last one included
SAMPLES_EACH = 8


@pytest.mark.timeout(900)
def test_setpoints_to_four_vehicles_of_a_hundred_are_used_within_two_control_periods():
    r = latency_trial(COUNT, MEASURED, SAMPLES_EACH, speed=1.0)
    assert r["lost"] == 0, r                                      # a lost setpoint is a failure
    assert {v: len(s) for v, s in r["by_vehicle"].items()} == {1 + i: SAMPLES_EACH for i in MEASURED}
    assert max(r["samples"]) <= TARGET_LATENCY_PERIODS, r
    assert min(r["samples"]) >= -1e-9, r    # never before it was sent: the vehicle's clock bound holds
