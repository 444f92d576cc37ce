"""Figures of the compiled core: one vehicle, batches, memory per vehicle, compile and cache start-up,
and the cost of the constrained allocation (CTL_ALLOC = 1) per control step.

Workload: the paper's airframe flying case c's manoeuvre (from rest to 3 m with roll 10, pitch 15,
yaw 20 degrees) under the paper's disturbances (eqs. 55-56, evaluated at every RK4 stage), ESO-PD at
1 kHz with one RK4 physics step per control step: the heaviest per-step path of the paper's cases.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba as nb
import numpy as np

from bench.report import AT_LEAST, AT_MOST, Measurement, median_of
from tiltsitl.allocation import constrained, linear
from tiltsitl.base import airframe
from tiltsitl.base.layout import CTRL, OUT, STATE
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.base.params import DIST_PAPER, ROW
from tiltsitl.core import Fleet, hold_setpoint

CONTROL_HZ = 1000.0
PARAMS = {"CTL_RATE_HZ": CONTROL_HZ, "SIM_PHYS_MULT": 1, "SIM_DIST_TYPE": DIST_PAPER}
TARGET_SINGLE_STEPS_S = 1_000_000
TARGET_BATCH_STEPS_S = 5_000_000
TARGET_BATCH_N = 16384
TARGET_BYTES_PER_VEHICLE = 1024
ALLOC_BUDGET_NS = 0.1e9 / CONTROL_HZ  # an allocation may take a tenth of the control period
SATURATED_MOTOR_MAX_RAD_S = 600.0     # mission/case_c_saturated.toml's motors
REPO = Path(__file__).resolve().parent.parent


def _setpoint() -> np.ndarray:
    return hold_setpoint((0.0, 0.0, -3.0), quat_from_euler(*np.radians([10.0, 15.0, 20.0])))


def _fleet(n: int, params: dict) -> Fleet:
    fleet = Fleet.create(airframe.load(), params, n=n)
    fleet.advance(1.0 / CONTROL_HZ, _setpoint())  # compiled (or loaded from the cache) before timing
    return fleet


def _timed_advance(n: int, sim_s: float, params: dict = PARAMS) -> dict:
    """One advance call of ``n`` vehicles over ``sim_s``: the vehicle-steps the core itself ran (from the
    step times it wrote in each vehicle's output row, not from ``sim_s``) and the wall seconds it took."""
    fleet = _fleet(n, params)
    sp = _setpoint()
    before = fleet.out[:, OUT.time_s].copy()
    t0 = time.perf_counter()
    fleet.advance(sim_s, sp)
    wall_s = time.perf_counter() - t0
    steps = int(np.rint((fleet.out[:, OUT.time_s] - before) * CONTROL_HZ).sum())
    return {"vehicles": n, "steps": steps, "wall_s": wall_s}


def _steps_per_s(n: int, sim_s: float, reps: int, params: dict = PARAMS) -> tuple[float, list[float], list[dict]]:
    """(median, samples, trials) of vehicle-steps per wall second over ``reps`` advance calls."""
    trials = [_timed_advance(n, sim_s, params) for _ in range(reps)]
    samples = [t["steps"] / t["wall_s"] for t in trials]
    return float(np.median(samples)), samples, trials


def single_vehicle(sim_s: float, reps: int) -> list[Measurement]:
    med, samples, trials = _steps_per_s(1, sim_s, reps)
    rtf = [s / CONTROL_HZ for s in samples]
    return [
        Measurement("single_steps_per_s", "single vehicle, control steps/s (1 kHz, RK4)", med, "steps/s",
                    samples, TARGET_SINGLE_STEPS_S, AT_LEAST, f"{sim_s:g} s simulated per repetition", trials),
        Measurement("single_realtime_factor", "single vehicle, real-time factor", med / CONTROL_HZ, "x",
                    rtf, TARGET_SINGLE_STEPS_S / CONTROL_HZ, AT_LEAST, "", trials),
    ]


def batch(sizes: list[int], vehicle_steps: float, reps: int, undisturbed: bool = False) -> list[Measurement]:
    """Vehicle-steps/s for each N, each repetition simulating about ``vehicle_steps`` vehicle-steps;
    ``undisturbed``: the same manoeuvre without the disturbance model (SIM_DIST_TYPE 0)."""
    params, key, what = (({**PARAMS, "SIM_DIST_TYPE": 0}, "_nodist", ", no disturbance") if undisturbed
                         else (PARAMS, "", ""))
    out = []
    for n in sizes:
        sim_s = max(vehicle_steps / n / CONTROL_HZ, 0.01)
        med, samples, trials = _steps_per_s(n, sim_s, reps, params)
        target = TARGET_BATCH_STEPS_S if n == TARGET_BATCH_N else None
        out.append(Measurement(f"batch_steps_per_s_n{n}{key}", f"batch N={n}{what}, vehicle-steps/s", med,
                               "steps/s", samples, target, AT_LEAST, f"{sim_s:g} s simulated per repetition",
                               trials))
    return out


def memory_per_vehicle() -> list[Measurement]:
    """Bytes per vehicle of what the core reads and writes: state x, controller c, parameter row;
    and with the optional last-output row (Fleet.out) that the SITL and the runner keep."""
    core_bytes = 8 * (STATE.size + CTRL.size + ROW.size)
    fleet = Fleet.create(airframe.load(), PARAMS, n=64)
    measured = (fleet.x.nbytes + fleet.c.nbytes + fleet.row.nbytes) / fleet.n
    assert measured == core_bytes, (measured, core_bytes)
    layout = f"state {STATE.size} + controller {CTRL.size} + parameter row {ROW.size} float64"
    return [
        Measurement("bytes_per_vehicle", "memory per vehicle (state + controller + params)", core_bytes, "B",
                    [core_bytes], TARGET_BYTES_PER_VEHICLE, AT_MOST, layout),
        Measurement("bytes_per_vehicle_with_out", "memory per vehicle with its output row", core_bytes + 8 * OUT.size,
                    "B", [core_bytes + 8 * OUT.size], None, AT_MOST,
                    f"+ output row {OUT.size} float64 (advance(keep_out=False) drops it)"),
    ]


_START_SCRIPT = """
import json, time
t0 = time.perf_counter()
from tiltsitl.base import airframe
from tiltsitl.core import Fleet, hold_setpoint
t1 = time.perf_counter()
Fleet.create(airframe.load(), {}, n=1).advance(0.001, hold_setpoint())
t2 = time.perf_counter()
Fleet.create(airframe.load(), {}, n=8).advance(0.001, hold_setpoint())
t3 = time.perf_counter()
print(json.dumps({"import_s": t1 - t0, "first_single_s": t2 - t1, "first_batch_s": t3 - t2}))
"""


def _start_up(cache_dir: str | None) -> dict:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    res = subprocess.run([sys.executable, "-c", _START_SCRIPT], env=env, cwd=REPO, capture_output=True,
                         text=True, check=True)
    return json.loads(res.stdout.strip().splitlines()[-1])


def _start_up_pairs(reps: int) -> tuple[list[dict], list[dict]]:
    """(cold, warm): each repetition starts once with a fresh, empty NUMBA_CACHE_DIR (everything
    compiles and is written to it), then once more with that directory (everything loads)."""
    cold, warm = [], []
    for _ in range(reps):
        with tempfile.TemporaryDirectory(prefix="tiltsitl-numba-") as d:
            cold.append(_start_up(d))
            warm.append(_start_up(d))
    return cold, warm


def start_up(reps: int, cold: bool) -> list[Measurement]:
    """Process start to the first single-vehicle step and the first batch step, in a subprocess each.
    Without ``cold``, only warm starts against the cache this process already uses."""
    if cold:
        cold_runs, warm_runs = _start_up_pairs(reps)
    else:
        cold_runs, warm_runs = [], [_start_up(None) for _ in range(reps)]
    out = []
    for name, runs in (("cold", cold_runs), ("warm", warm_runs)):
        if not runs:
            continue
        total = [r["import_s"] + r["first_single_s"] + r["first_batch_s"] for r in runs]
        compile_s = [r["first_single_s"] + r["first_batch_s"] for r in runs]
        out.append(Measurement(f"start_{name}_total_s", f"start-up, {name} cache: import + first steps",
                               float(np.median(total)), "s", total, None, AT_MOST,
                               "import, then a first single-vehicle and a first batch step"))
        out.append(Measurement(f"start_{name}_compile_s", f"start-up, {name} cache: compile or load of the core",
                               float(np.median(compile_s)), "s", compile_s, None, AT_MOST,
                               "first single-vehicle call + first parallel-batch call"))
    return out


@nb.njit(cache=True, nogil=True)
def _allocate_many(table, wrenches, reps, kf, n_max, use_constrained, w_f, w_m, n, a):
    for _ in range(reps):
        for i in range(wrenches.shape[0]):
            if use_constrained:
                constrained.allocate(table, wrenches[i], kf, 0.0, n_max, -np.pi, np.pi, 0, w_f, w_m, n, a)
            else:
                linear.allocate(table, wrenches[i], kf, 0.0, n_max, -np.pi, np.pi, 0, n, a)


def _wrenches(af, n_max: float, count: int, saturated: bool) -> np.ndarray:
    """Body wrenches around hover of case c's size that fit (or do not fit) motors of n_max."""
    rng = np.random.default_rng(0)
    table = constrained.allocation_tables(af)[0]
    out = []
    N, mu = np.empty(8), np.empty(4)
    while len(out) < count:
        w = np.concatenate([rng.normal(0.0, 15.0, 3) + [0.0, 0.0, -22.3], rng.normal(0.0, 2.0, 3)])
        it = constrained.solve(table, w, af.kf_n_s2 * n_max ** 2, 0, 1.0, 100.0, 1e-4, N, mu)
        if (it != 0) == saturated:
            out.append(w)
    return np.array(out)


def _ns_per_allocation(af, wrenches: np.ndarray, use_constrained: bool, calls: int) -> float:
    table = constrained.allocation_tables(af)[0]
    n, a = np.empty(4), np.empty(4)
    args = (af.kf_n_s2, SATURATED_MOTOR_MAX_RAD_S, use_constrained, 1.0, 100.0, n, a)
    _allocate_many(table, wrenches[:1], 1, *args)  # compiled before timing
    reps = max(1, calls // len(wrenches))
    t0 = time.perf_counter()
    _allocate_many(table, wrenches, reps, *args)
    return (time.perf_counter() - t0) / (reps * len(wrenches)) * 1e9


def allocation_cost(reps: int, calls: int) -> list[Measurement]:
    """ns per allocation in a compiled loop (the core's call, without the rest of the step): the linear
    allocator, the constrained one on wrenches that fit 600 rad/s motors (it returns the pseudo-inverse),
    on wrenches that do not (the Newton iteration runs), and its slowest single wrench; then the
    single-vehicle figure again with CTL_ALLOC = 1 on case c at 600 rad/s (the start-up saturates)."""
    af = airframe.load()
    fit = _wrenches(af, SATURATED_MOTOR_MAX_RAD_S, 64, False)
    sat = _wrenches(af, SATURATED_MOTOR_MAX_RAD_S, 64, True)
    out = []
    for key, label, w, con in (("alloc_ns_linear", "allocation, linear (eq. 35, clipping)", fit, False),
                               ("alloc_ns_constrained_fit", "allocation, constrained, wrench fits", fit, True),
                               ("alloc_ns_constrained_sat", "allocation, constrained, saturated", sat, True)):
        med, samples = median_of(lambda: _ns_per_allocation(af, w, con, calls), reps)
        out.append(Measurement(key, label, med, "ns", samples, ALLOC_BUDGET_NS, AT_MOST,
                               f"mean over {len(w)} wrenches of case c's size, 600 rad/s motors"))
    worst = [max(_ns_per_allocation(af, sat[i:i + 1], True, calls // len(sat)) for i in range(len(sat)))
             for _ in range(reps)]
    out.append(Measurement("alloc_ns_constrained_worst", "allocation, constrained, slowest saturated wrench",
                           float(np.median(worst)), "ns", worst, ALLOC_BUDGET_NS, AT_MOST,
                           "the slowest of the 64 saturated wrenches, each timed on its own"))
    params = {**PARAMS, "CTL_ALLOC": 1}
    af600 = dataclasses.replace(af, motor_max_rad_s=SATURATED_MOTOR_MAX_RAD_S)

    def steps() -> float:
        fleet = Fleet.create(af600, params, n=1)
        t0 = time.perf_counter()
        fleet.advance(2.0, _setpoint())  # from rest: the first 1.2 s saturate
        return 2.0 * CONTROL_HZ / (time.perf_counter() - t0)

    steps()  # compiled before timing
    med, samples = median_of(steps, reps)
    out.append(Measurement("single_steps_per_s_alloc1", "single vehicle, CTL_ALLOC=1, 600 rad/s, steps/s", med,
                           "steps/s", samples, CONTROL_HZ, AT_LEAST,
                           "case c's start-up from rest, 2 s per repetition; target: real time (1 ms a step)"))
    return out
