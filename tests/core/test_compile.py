"""The compiled core's variants (``core.VARIANTS``): a call compiles, or loads from numba's cache, only the
variant its vehicles need, the runner names that variant before it says it compiles, and
``core.compile_in_background`` warms the others in a process of its own at a low priority.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest

from tiltsitl import core, runner
from tiltsitl.base import airframe
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.reference import mission as mission_mod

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


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_the_variant_a_run_needs_is_named_and_found_in_the_cache_after_it_ran():
    af = airframe.load()
    hover = dataclasses.replace(mission_mod.load(mission_mod.shipped()["case_d"]).runs[0], duration_s=0.01)
    for params, variant in (({"CTL_ALLOC": 0}, (False, False)), ({"CTL_ALLOC": 0, "SIM_SENS_PRESET": 2}, (True, False)),
                            ({}, (False, True)), ({"SIM_SENS_PRESET": 1}, (True, True))):   # CTL_ALLOC 1 the default
        assert core.kernel_variant(core.parameter_row(af, params)[np.newaxis]) == variant
        runner.simulate_run(dataclasses.replace(hover, params=params), af, steps=1)   # compiled or loaded, cached
        assert variant in core.cached_variants()


def test_an_empty_cache_holds_no_variant_and_a_server_would_warm_them_all():
    # a fresh install's cache: numba's index is read from an empty folder (nothing is compiled here)
    code = "from tiltsitl import core; print(sorted(core.cached_variants()), core.uncached_variants())"
    env = {**os.environ, "NUMBA_CACHE_DIR": tempfile.mkdtemp()}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120,
                         check=True).stdout.split("\n")[0]
    assert out == "[] ['plain', 'sensors', 'constrained']"


def test_compile_in_background_runs_niced_and_ends():
    proc = core.compile_in_background(("plain",))   # cached here: it loads and ends within seconds
    stat = Path(f"/proc/{proc.pid}/stat").read_text()
    assert int(stat.rsplit(")", 1)[1].split()[16]) >= 10   # field 19, nice: it takes only an idle core
    assert proc.wait(timeout=300) == 0
