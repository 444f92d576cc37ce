"""Figures of the controller contract (control/user.py): what a user controller costs per control step
against the built-in ESO-PD, what the indirect call through numba's function type costs on its own, how long
a new controller's first run takes, and the speed of the Python path (``--python``).

Workload: the core figures' (case c's manoeuvre under the paper's disturbances, 1 kHz, one RK4 step per
control step), one vehicle, CPU time of the calling process.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

from bench.core_figures import CONTROL_HZ, PARAMS, _setpoint
from bench.report import AT_LEAST, AT_MOST, Measurement
from tiltsitl import runner
from tiltsitl.base import airframe
from tiltsitl.control import user
from tiltsitl.core import Fleet
from tiltsitl.reference import mission

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "controllers"
RELAY = "relay"   # the Python path's compiled stand-in: copies its memory into the wrench, nothing else
TARGET_PYTHON_RTF = 20.0      # issue 21: >= 20x real time at 1 kHz for a trivial PD in Python
TARGET_NEW_CONTROLLER_S = 10.0  # issue 21: a new controller's first run, beyond its own compile


def _ns_per_step(controller, sim_s: float, reps: int) -> float:
    fleet = Fleet.create(airframe.load(), PARAMS, controller=controller)
    sp = _setpoint()
    fleet.advance(0.01, sp)   # compiled or loaded
    best = float("inf")
    for _ in range(reps):
        t0 = time.process_time()
        fleet.advance(sim_s, sp)
        best = min(best, time.process_time() - t0)
    return best / (sim_s * CONTROL_HZ) * 1e9


@nb.njit(cache=True)
def _call_many(fn, n, state, ref, prm, mem, out):
    acc = 0.0
    for k in range(n):
        fn(k * 1e-3, state, ref, 1e-3, prm, prm, mem, out)
        acc += out[0]
    return acc


def indirect_call_ns(calls: int = 2_000_000) -> float:
    """ns per call of a compiled function through its function type (the relay's control: six copies)."""
    fn = user.load(EXAMPLES / "pd_python.py", compiled=False).functions[0]
    a, out = np.zeros(32), np.zeros(6)
    _call_many(fn, 10, a[:13], a[:21], a[:16], a, out)
    t0 = time.process_time()
    _call_many(fn, calls, a[:13], a[:21], a[:16], a, out)
    return (time.process_time() - t0) / calls * 1e9


def per_step(sim_s: float, reps: int) -> list[Measurement]:
    rows = {"eso_pd": None, RELAY: user.load(EXAMPLES / "pd_python.py", compiled=False)}
    rows.update({name: user.load(EXAMPLES / f"{name}.py") for name in ("template", "se3", "lqr")})
    out = []
    for name, controller in rows.items():
        ns = _ns_per_step(controller, sim_s, reps)
        what = "built-in ESO-PD (inlined)" if controller is None else f"user controller {controller.name}"
        out.append(Measurement(f"ctl_{name}_ns_per_step", f"{what}, CPU ns per control step", ns, "ns",
                               [ns], None, AT_MOST, f"best of {reps} x {sim_s:g} s simulated"))
    call = indirect_call_ns()
    out.append(Measurement("ctl_indirect_call_ns", "one call through the function type (relay's control)", call,
                           "ns", [call], None, AT_MOST, "a compiled loop calling it 2e6 times"))
    return out


def python_path(sim_s: float) -> list[Measurement]:
    m = mission.load(mission.resolve("case_c"))
    run = m.flown_by(user.load(EXAMPLES / "pd_python.py", compiled=False).spec).runs[0]
    runner.simulate_python(run, m.airframe, steps=10)
    t0 = time.process_time()
    _, _, fleet = runner.simulate_python(run, m.airframe, steps=int(sim_s * CONTROL_HZ))
    rtf = sim_s / (time.process_time() - t0)
    return [Measurement("ctl_python_realtime_factor", "Python path (--python), PD in Python, real-time factor", rtf,
                        "x", [rtf], TARGET_PYTHON_RTF, AT_LEAST, f"{sim_s:g} s of case c at 1 kHz, CPU time")]


FIRST_RUN = """
import json, sys, time
t0 = time.perf_counter()
from tiltsitl.control import user
from tiltsitl import core
from tiltsitl.base import airframe
t1 = time.perf_counter()
c = user.load(sys.argv[1])
t2 = time.perf_counter()
core.Fleet.create(airframe.load(), {}, controller=c).advance(0.01, core.hold_setpoint())
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "load_s": t2 - t1, "first_run_s": t3 - t2}))
"""


def new_controller() -> list[Measurement]:
    """A controller file no process has compiled yet (a fresh copy of the SE(3) example): its load (numba
    compiles its functions and the bounds-checked probe) and the first run (the kernel from the cache)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fresh_se3.py"
        shutil.copy(EXAMPLES / "se3.py", path)
        res = subprocess.run([sys.executable, "-c", FIRST_RUN, str(path)], capture_output=True, text=True, check=True)
    r = json.loads(res.stdout.strip().splitlines()[-1])
    total = r["load_s"] + r["first_run_s"]
    return [Measurement("ctl_new_load_s", "a new controller: load (its compile + probe)", r["load_s"], "s",
                        [r["load_s"]], None, AT_MOST, "a fresh copy of examples/controllers/se3.py"),
            Measurement("ctl_new_first_run_s", "a new controller: its load and first run", total, "s", [total],
                        TARGET_NEW_CONTROLLER_S, AT_MOST, "the kernel for user controllers from the cache")]


def all_figures(quick: bool) -> list[Measurement]:
    return (per_step(sim_s=2.0 if quick else 20.0, reps=3 if quick else 5)
            + python_path(sim_s=1.0 if quick else 5.0) + new_controller())
