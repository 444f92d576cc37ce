"""A runtime switch to a kernel variant numba's cache does not hold (``sitl.kernel_switch``): the real ``tiltsitl
serve`` on a cache in which the variant with sensors is cold (``bench.kernel_switch.forget_variant``: its entry
points compile again, the stages they call load) keeps its clock going while it compiles in the background,
answers the PARAM_SET with the value set, says so, and switches at a logic pass once the cache holds it; a
variant that is cached switches at once; a compile that fails leaves the old value and says why."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest
from sitl_support import Gcs, Server, free_udp_port

from bench.kernel_switch import copy_cache, forget_variant, set_param
from tiltsitl.mavlink.wire import param_value_of, statustext_text

pytestmark = pytest.mark.slow(60)   # a background compile of the entry points: a minute on a loaded machine

SWITCH_TIMEOUT_S = 300.0   # wall: the entry points with sensors compiled at nice 10 on a loaded machine
MOVING_S = 3.0             # wall seconds right after the switch in which the vehicle's clock must move on ...
MOVED_AT_LEAST_S = 1.0     # ... by at least this much (a stall: not at all, for the compile's tens of seconds)


def echo(gcs: Gcs, name: str, timeout_s: float = 10.0) -> float:
    m = gcs.wait("PARAM_VALUE", lambda m: statustext_text(m.param_id) == name, timeout_s=timeout_s)
    return param_value_of(m)


@pytest.fixture(scope="module")
def cold_sensors(tmp_path_factory):
    """A copy of this tree's numba cache without the kernel with sensors (its four entry points)."""
    cache = tmp_path_factory.mktemp("numba-cache")
    copy_cache(cache)
    forget_variant(cache, sensing=True)
    return cache


def test_a_switch_to_a_cold_kernel_keeps_the_clock_and_takes_effect_when_compiled(cold_sensors, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cold_sensors))
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}") as srv:
            gcs.connect()
            set_param(gcs, "SIM_SENS_PRESET", 1)
            assert echo(gcs, "SIM_SENS_PRESET") == 1.0          # the value set, at once
            first = gcs.wait("ATTITUDE").time_boot_ms
            wall0 = time.monotonic()
            while time.monotonic() - wall0 < MOVING_S:
                m = gcs.pump(0.05)
                if m is not None and m.get_type() == "ATTITUDE":
                    last = m.time_boot_ms
            assert (last - first) / 1e3 >= MOVED_AT_LEAST_S, (first, last)   # flying on, not compiling in the loop
            gcs.wait("STATUSTEXT", lambda m: gcs.texts[-1].endswith("is loaded"), timeout_s=SWITCH_TIMEOUT_S)
            assert srv.stop() == 0
        texts = [t for t in gcs.texts if t.startswith("SIM_SENS_PRESET")]
        assert texts == ["SIM_SENS_PRESET 1: compiling the core with sensors and the constrained allocation in the "
                         "background; flying on the kernel it has until then",
                         "SIM_SENS_PRESET 1 in effect: the core with sensors and the constrained allocation is loaded"]
    finally:
        gcs.close()


def test_a_switch_to_a_cached_kernel_is_at_once_and_says_nothing():
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}"):
            gcs.connect()
            set_param(gcs, "SIM_SENS_PRESET", 1)
            assert echo(gcs, "SIM_SENS_PRESET") == 1.0
            gcs.wait("ATTITUDE")
            time.sleep(0.5)
            while gcs.pump(0.0) is not None:
                pass
        assert not [t for t in gcs.texts if "SIM_SENS_PRESET" in t]
    finally:
        gcs.close()


FAILING_COMPILE = """
import subprocess, sys
import numpy as np
from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.sitl.kernel_switch import Kernels
from tiltsitl.sitl.protocol.params import ParamStore
rows = np.stack([core.parameter_row(airframe.load(), {})] * 2)
fails = [sys.executable, "-c", "raise SystemExit(3)"]
kernels = Kernels(rows, start_compile=lambda params, nice: subprocess.Popen(fails))
store = ParamStore(rows[1], {}, kernels)
store.set("SIM_SENS_PRESET", 1)
print(store.get("SIM_SENS_PRESET"), rows[1, core.ROW.SIM_SENS_PRESET], kernels.compiles[0].proc.wait())
said = []
for _ in range(100):
    said += store.switch_kernel()
    if not store.deferred:
        break
print(store.get("SIM_SENS_PRESET"))
print("|".join(said))
"""


def test_a_failed_compile_keeps_the_old_value_and_says_why(tmp_path):
    """The store's logic on an empty cache (nothing is compiled: a process that fails stands for the compile)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", FAILING_COMPILE], env=env, capture_output=True, text=True, timeout=120,
                         check=True).stdout.splitlines()
    assert out[0] == "1.0 0.0 3"            # read back as set; the row (the core) keeps 0 while it waits
    assert out[1] == "0.0"                  # dropped
    assert out[2] == ("SIM_SENS_PRESET 1: compiling the core with sensors and the constrained allocation in the "
                      "background; flying on the kernel it has until then|SIM_SENS_PRESET 1 not applied: compiling "
                      "the core with sensors and the constrained allocation failed (exit code 3)")
