"""The suite's shared helpers (``sitl_support``) sit beside this file: pytest puts this folder on sys.path
for every test below it (its default 'prepend' import mode), so each test folder mirrors the package
tree without being a package itself.

``make test`` runs the suite on every core (pytest-xdist, one test file per worker at a time). Two hooks
make that pay off:

- modules marked ``slow(SECONDS)`` (a fresh install, a dask cluster, long flights; SECONDS is the module's
  time on an idle machine) are handed out first, longest first, so the long poles start at once and the
  workers finish together instead of one waiting on the last of them;
- before the workers start, the controller compiles the numba kernels once into their on-disk cache.
  Otherwise every worker, and every ``tiltsitl serve`` the first tests start, compiles the same kernels
  at the same time (tens of seconds each) and the first servers miss their start-up deadline.
"""

from __future__ import annotations

import multiprocessing
import subprocess
import sys
from pathlib import Path

import numpy as np

from tiltsitl import core
from tiltsitl.base import airframe as airframes
from tiltsitl.telemetry import tlog


def pytest_collection_modifyitems(config, items):
    # a stable sort: the slow modules first, longest first; everything else in its usual order
    def seconds(item) -> float:
        mark = item.get_closest_marker("slow")
        return mark.args[0] if mark and mark.args else (1.0 if mark else 0.0)
    items.sort(key=lambda item: -seconds(item))


def pytest_sessionstart(session):
    config = session.config
    is_controller = not hasattr(config, "workerinput")
    if is_controller and (config.getoption("numprocesses", None) or 0):
        _compile_kernels()


def _compile_kernels() -> None:
    """Run every compiled entry point once on a tiny fleet (``_warm``), so numba writes its cache before
    anyone needs it: the kernel without sensors and the one with them (``SENSOR_WARMUP``: the runs,
    sweeps and servers of the suite with SIM_SENS_PRESET). The two compile side by side, one process
    each (on two cores about half the time of one after the other); both write entries into the same
    cache index files, so a fresh interpreter then loads them all and compiles again whatever a clash
    of the two writers lost."""
    other = multiprocessing.get_context("fork").Process(target=_warm, args=(SENSOR_WARMUP,))
    other.start()
    _warm({})
    other.join()
    if other.exitcode != 0:
        raise RuntimeError(f"compiling the kernel with sensors failed (exit code {other.exitcode})")
    subprocess.run([sys.executable, "-c", "import conftest; conftest._warm({}); "
                    "conftest._warm(conftest.SENSOR_WARMUP)"], cwd=Path(__file__).parent, check=True)


def _warm(params: dict) -> None:
    """Every compiled entry point once, for a fleet of ``params`` (the argument types its callers use)."""
    airframe = airframes.load()
    for n in (1, core.PARALLEL_MIN_VEHICLES):
        fleet = core.Fleet.create(airframe, params, n=n)
        hold = core.hold_setpoint()
        fleet.advance(0.01, hold)
        fleet.advance(0.01, hold, log_hz=100.0)
        fleet.advance(0.01, hold, keep_out=False)
        fleet.advance_each(0.002, np.tile(hold, (n, 1)))
    big = core.Fleet.create(airframe, params, n=core.PARALLEL_MIN_VEHICLES)
    steps = core.PARALLEL_MIN_VEHICLE_STEPS / big.n / float(big.row[0, core.ROW.CTL_RATE_HZ])
    big.advance_each(steps, np.tile(core.hold_setpoint(), (big.n, 1)))   # the threaded path
    tlog.crc_many(np.zeros((1, 8), dtype=np.uint8), np.array([8]))


SENSOR_WARMUP = {"SIM_SENS_PRESET": 1}  # any preset: the kernel with sensors is one for all of them
