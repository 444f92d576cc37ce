"""The suite's shared helpers (``sitl_support``) sit beside this file: pytest puts this folder on sys.path
for every test below it (its default 'prepend' import mode), so each test folder mirrors the package
tree without being a package itself.

The suite comes in two parts that together are the whole of it. ``make test`` is the quick one: every
test not marked ``slow``, on every core (pytest-xdist, one test file per worker at a time), in under four
minutes of pytest on a 2-core machine. ``make test-slow`` runs the tests marked ``slow(SECONDS)``: flights of
many simulated seconds, MAVSDK and MAVProxy sessions, a fresh install, a dask cluster (SECONDS: the test's,
or with ``pytestmark`` the module's, time on an idle machine). CI runs both (``.ci/run``). A test is marked
slow for its time alone, never because it is flaky; it is tested as hard in either part. Two hooks:

- the slow tests are handed out first, longest first, so the long poles start at once and the workers
  finish together instead of one waiting on the last of them;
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
import pytest

from tiltsitl import core
from tiltsitl.base import params
from tiltsitl.telemetry import tlog


@pytest.fixture(autouse=True, scope="module")
def _parameter_registry():
    """The parameter registry as it was before each test module: a user controller a test (or a module's
    fixture) loads registers its parameters in this process (``params.register``), and a later module in the
    same worker would otherwise expect them of a server, which has none."""
    kept, by_name = list(params.PARAMS), dict(params.BY_NAME)
    yield
    params.PARAMS[:] = kept
    params.BY_NAME.clear()
    params.BY_NAME.update(by_name)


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
    """Compile every variant of the kernel (``core.VARIANTS``: without sensors, with them, with the
    constrained allocation) and each entry point once (``core.warm``), so numba writes its cache before
    anyone needs it. Two processes side by side: this one the variants without sensors, a fork the one with
    them (each compiles the shared stages itself: on two cores that ends sooner than one after the other).
    Both write entries into the same cache index files, so a fresh interpreter then loads them all and
    compiles again whatever a clash of the two writers lost."""
    other = multiprocessing.get_context("fork").Process(target=core.warm, args=(core.VARIANTS["sensors"],))
    other.start()
    core.warm(core.VARIANTS["plain"])
    core.warm(core.VARIANTS["constrained"])
    tlog.crc_many(np.zeros((1, 8), dtype=np.uint8), np.array([8]))
    other.join()
    if other.exitcode != 0:
        raise RuntimeError(f"compiling the kernel with sensors failed (exit code {other.exitcode})")
    subprocess.run([sys.executable, "-c", "from tiltsitl import core\nfor p in core.VARIANTS.values(): core.warm(p)"],
                   cwd=Path(__file__).parent, check=True)
