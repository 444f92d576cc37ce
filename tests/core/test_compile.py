"""The compiled core's variants (``core.VARIANTS``): a call compiles, or loads from numba's cache, only the
variant its vehicles need, the runner names that variant before it says it compiles, and
``core.compile_in_background`` warms the others in a process of its own at a low priority.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from tiltsitl import core, runner
from tiltsitl.base import airframe
from tiltsitl.base.math3d import quat_from_euler

SATURATED = dataclasses.replace(airframe.load(), motor_max_rad_s=600.0)   # case c's start-up saturates these
SETPOINT = core.hold_setpoint((0.0, 0.0, -3.0), quat_from_euler(*np.radians([10.0, 15.0, 20.0])))


def _log(params: list[dict]) -> np.ndarray:
    fleet = core.Fleet.create(SATURATED, params)
    return fleet.advance(0.3, SETPOINT, log_hz=100.0)


def test_only_the_vehicles_that_ask_for_it_get_the_constrained_allocation():
    paper, constrained = {"CTL_ALLOC": 0}, {"CTL_ALLOC": 1}   # the pseudo-inverse alone; the default
    both = _log([paper, constrained])   # one call: the kernel with the constrained allocation
    alone = [_log([paper]), _log([constrained])]   # the first without it, compiled out
    for i in range(2):
        assert np.array_equal(both[i], alone[i][0], equal_nan=True)
    assert not np.array_equal(both[0], both[1], equal_nan=True)   # saturated: the allocations differ


def test_the_runner_names_the_variant_a_run_needs_and_finds_it_in_the_cache():
    af = airframe.load()
    for params, variant in (({"CTL_ALLOC": 0}, (False, False)), ({"CTL_ALLOC": 0, "SIM_SENS_PRESET": 2}, (True, False)),
                            ({}, (False, True)), ({"SIM_SENS_PRESET": 1}, (True, True))):   # CTL_ALLOC 1 the default
        assert runner.kernel_variant(af, params) == variant
        runner.simulate_run(_Run(params), af, steps=1)   # compiled or loaded, and written to the cache
        assert variant in runner.cached_kernels()


@dataclasses.dataclass
class _Run:
    """What simulate_run reads of a mission's run: a short hover."""

    params: dict
    duration_s: float = 0.01

    class initial:
        pos_ned_m, quat = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)

    def setpoints(self, t: np.ndarray) -> np.ndarray:
        return np.tile(core.hold_setpoint(), (len(t), 1))

    def reference_table(self, rate_hz: float) -> np.ndarray:
        return self.setpoints(np.arange(int(round(self.duration_s * rate_hz)) + 1) / rate_hz)


def test_compile_in_background_runs_niced_and_ends():
    proc = core.compile_in_background(("plain",))   # cached here: it loads and ends within seconds
    stat = Path(f"/proc/{proc.pid}/stat").read_text()
    assert int(stat.rsplit(")", 1)[1].split()[16]) >= 10   # field 19, nice: it takes only an idle core
    assert proc.wait(timeout=300) == 0
