"""Figures of ``tiltsitl sweep``: end to end against the core alone on the same vehicles, memory per
vehicle in flight, one against two single-threaded dask workers, a 10^5-vehicle sweep, and from the
cluster's measured per-vehicle cost and per-task overhead the time of 10^6 and 10^7 vehicles.

Workload: mission/sweep_inertia.toml (case d's roll step, 6 s at 1 kHz) with SIM_J_SCALE over
0.3..3, as in the README. "End to end" is the ``tiltsitl sweep`` process from start to exit (imports,
cache load, flight, metrics, results.csv, summary.json); "core alone" is one ``Fleet.advance`` of the
same vehicles over the same setpoint table without logs. Memory is the process's peak resident set
(``wait4``) above that of the same command with BASE_VEHICLES vehicles, per vehicle in flight at once
(one chunk).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.report import AT_LEAST, AT_MOST, Measurement, median_of
from tiltsitl import core, runner
from tiltsitl.base import airframe
from tiltsitl.reference import mission
from tiltsitl.sweep import batch, variation
from tiltsitl.sweep import cluster as cluster_mod

MISSION = mission.resolve("sweep_inertia")   # the shipped mission, wherever the package is installed
TILTSITL = Path(sys.executable).parent / "tiltsitl"
TARGET_RATIO = 0.85                 # end to end / core alone (issue 22)
TARGET_CORES = 1.9                  # CPU seconds per wall second of the sweep process: both cores busy
TARGET_BYTES_IN_FLIGHT = 10 * 1024  # per vehicle in flight
TARGET_SPEEDUP = 1.8                # two single-threaded workers against one
BASE_VEHICLES = 8
CASE_C_STEPS = 20_000               # one case-c vehicle: 20 s at 1 kHz
ESTIMATE_VEHICLES = (10**6, 10**7)
ESTIMATE_NODES = (1, 8, 64)         # nodes like this one (its cores each a single-threaded worker)


def _vary(n: int) -> str:
    return f"SIM_J_SCALE=0.3:3:{n}"


def _vehicles(n: int) -> list[batch.Vehicle]:
    (run,) = mission.load(MISSION).runs
    return batch.plan([run], variation.grid([variation.parse_variation(_vary(n))]))


def core_alone_steps_per_s(n: int) -> float:
    """One advance of the sweep's n vehicles over the whole run, no log: the core's own rate."""
    vehicles = _vehicles(n)
    run = vehicles[0].run
    rate = vehicles[0].control_rate_hz
    af = airframe.load()
    sp = runner.reference_table(run, rate)
    core.Fleet.create(af, {}, n=core.PARALLEL_MIN_VEHICLES).advance(0.01, sp, sp_t0=0.0, sp_dt=1.0 / rate)
    fleet = core.Fleet.create(af, [v.params for v in vehicles], pos_ned_m=run.initial.pos_ned_m,
                              quat=run.initial.quat)
    t0 = time.perf_counter()
    fleet.advance(run.duration_s, sp, sp_t0=0.0, sp_dt=1.0 / rate, keep_out=False)
    return batch.vehicle_steps(vehicles) / (time.perf_counter() - t0)


def sweep_process(n: int, *extra: str, mission_path: Path = MISSION) -> tuple[float, float, dict]:
    """(wall s from process start to exit, peak resident bytes, timing.json) of one ``tiltsitl sweep``; its CPU
    seconds (user and system, ``wait4``) go into the timing as ``process_cpu_s``."""
    with tempfile.TemporaryDirectory(prefix="tiltsitl-bench-sweep-") as d:
        argv = [str(TILTSITL), "sweep", str(mission_path), "--vary", _vary(n), "--no-plots", "--out", d, "--yes",
                *extra]
        t0 = time.perf_counter()
        proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        _, status, usage = os.wait4(proc.pid, 0)
        wall = time.perf_counter() - t0
        proc.returncode = os.waitstatus_to_exitcode(status)
        err = proc.stderr.read()
        proc.stderr.close()
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}: {err[-2000:]}")
        timing = json.loads((Path(d) / batch.TIMING_NAME).read_text())
    timing["process_cpu_s"] = usage.ru_utime + usage.ru_stime
    return wall, usage.ru_maxrss * 1024.0, timing


def end_to_end(n: int, reps: int) -> list[Measurement]:
    steps = batch.vehicle_steps(_vehicles(n))
    core_rate, core_samples = median_of(lambda: core_alone_steps_per_s(n), reps)
    runs = [sweep_process(n) for _ in range(reps)]
    e2e = sorted(steps / w for w, _, _ in runs)
    e2e_rate = e2e[len(e2e) // 2]
    cores = sorted(t["process_cpu_s"] / w for w, _, t in runs)
    _, base_rss, _ = sweep_process(BASE_VEHICLES)
    in_flight = min(n, batch.LOCAL_CHUNK)
    per_vehicle = [(rss - base_rss) / in_flight for _, rss, _ in runs]
    what = f"{n} vehicles x {steps // n} steps, {MISSION.name} --vary {_vary(n)} --no-plots"
    return [
        Measurement(f"sweep_core_steps_per_s_n{n}", f"sweep N={n}: core alone, vehicle-steps/s", core_rate, "steps/s",
                    core_samples, None, AT_LEAST, "one Fleet.advance of the same vehicles, no log"),
        Measurement(f"sweep_e2e_steps_per_s_n{n}", f"sweep N={n}: end to end, vehicle-steps/s", e2e_rate, "steps/s",
                    e2e, None, AT_LEAST, what),
        Measurement(f"sweep_e2e_over_core_n{n}", f"sweep N={n}: end to end / core alone", e2e_rate / core_rate, "x",
                    [r / core_rate for r in e2e], TARGET_RATIO, AT_LEAST, "process start to exit against the core"),
        Measurement(f"sweep_cores_n{n}", f"sweep N={n}: cores busy, end to end", cores[len(cores) // 2], "cores",
                    cores, TARGET_CORES, AT_LEAST, "CPU s (user + system) over wall s of the process"),
        Measurement(f"sweep_rss_mb_n{n}", f"sweep N={n}: peak resident memory", max(r for _, r, _ in runs) / 2**20,
                    "MB", [r / 2**20 for _, r, _ in runs], None, AT_MOST, f"{BASE_VEHICLES} vehicles: "
                    f"{base_rss / 2**20:.0f} MB"),
        Measurement(f"sweep_bytes_in_flight_n{n}", f"sweep N={n}: memory per vehicle in flight",
                    max(per_vehicle), "B", per_vehicle, TARGET_BYTES_IN_FLIGHT, AT_MOST,
                    f"peak RSS above the {BASE_VEHICLES}-vehicle sweep's, over {in_flight} vehicles in flight"),
    ]


def cluster_scaling(n: int) -> tuple[list[Measurement], dict]:
    """The same sweep on local:1 and local:2 (single-threaded worker processes); the flight's wall time
    (timing.json: after the workers are up, checked and warm) and the whole process's."""
    one = sweep_process(n, "--cluster", "local:1")
    two = sweep_process(n, "--cluster", "local:2")
    speedup = one[2]["wall_s"] / two[2]["wall_s"]
    facts = two[2]
    steps_per_vehicle = batch.vehicle_steps(_vehicles(n)) / n
    per_vehicle_s = one[2]["wall_s"] / n  # one worker: the cost of a vehicle with its share of task overhead
    what = f"{n} vehicles; chunks of {facts['vehicles_per_chunk']}"
    out = [
        Measurement(f"sweep_cluster_speedup_n{n}", "sweep on dask: 2 workers over 1, speed-up", speedup, "x",
                    [speedup], TARGET_SPEEDUP, AT_LEAST, what + f"; {one[2]['wall_s']:.1f} s against {two[2]['wall_s']:.1f} s"),
        Measurement(f"sweep_cluster_e2e_s_w2_n{n}", "sweep on dask local:2, process start to exit", two[0], "s",
                    [two[0]], None, AT_MOST, "cluster start, worker check and warm-up included"),
        Measurement("sweep_cluster_task_overhead_ms", "dask: round trip of an empty task", 1e3 * facts["task_overhead_s"],
                    "ms", [1e3 * facts["task_overhead_s"]], None, AT_MOST, "median of 5, what a chunk costs beyond its flight"),
        Measurement("sweep_cluster_vehicle_ms", "dask: one vehicle on one worker thread", 1e3 * per_vehicle_s, "ms",
                    [1e3 * per_vehicle_s], None, AT_MOST, f"{steps_per_vehicle:.0f} steps, overheads shared in"),
    ]
    return out, {"vehicle_s": per_vehicle_s, "steps_per_vehicle": steps_per_vehicle,
                 "overhead_s": facts["task_overhead_s"], "chunk": facts["vehicles_per_chunk"]}


def estimates(cost: dict, cores_per_node: int) -> list[Measurement]:
    """Wall time of 10^6 and 10^7 case-c vehicles on N such nodes: per-vehicle cost scaled to case c's
    steps, divided among N x cores workers, plus the task overhead of chunks sized by the sweep's rule."""
    per_step = cost["vehicle_s"] / cost["steps_per_vehicle"]
    vehicle_s = per_step * CASE_C_STEPS
    out = []
    for v in ESTIMATE_VEHICLES:
        for nodes in ESTIMATE_NODES:
            threads = nodes * cores_per_node
            chunk = cluster_mod.chunk_size(cost["overhead_s"], vehicle_s, v, threads, batch.memory_chunk(256 * 2**20))
            chunks = math.ceil(v / chunk)
            wall = (v * vehicle_s + chunks * cost["overhead_s"]) / threads
            out.append(Measurement(f"sweep_estimate_{v:.0e}_case_c_{nodes}_nodes_h".replace("+0", ""),
                                   f"estimate: {v:.0e} case-c vehicles on {nodes} node(s)", wall / 3600.0, "h",
                                   [wall / 3600.0], None, AT_MOST,
                                   f"{threads} workers, chunks of {chunk}, {1e3 * vehicle_s:.1f} ms per vehicle"))
    return out


def large(n: int, duration_s: float) -> list[Measurement]:
    """One sweep of n vehicles end to end on local:2 (the way a cluster runs it), the mission cut to
    ``duration_s``: time and cost per vehicle."""
    text = MISSION.read_text().replace("duration_s = 6.0", f"duration_s = {duration_s}").replace(
        "window_s = [1.0, 6.0]", f"window_s = [1.0, {duration_s}]")
    with tempfile.TemporaryDirectory(prefix="tiltsitl-bench-mission-") as d:
        path = Path(d) / "sweep_inertia_short.toml"
        path.write_text(text)
        wall, rss, timing = sweep_process(n, "--cluster", "local:2", mission_path=path)
    return [
        Measurement(f"sweep_large_s_n{n}", f"sweep of {n:,} vehicles on local:2, end to end", wall, "s", [wall], None,
                    AT_MOST, f"{duration_s:g} s at 1 kHz each; {timing['chunks']} chunks of "
                             f"{timing['vehicles_per_chunk']}; client peak RSS {rss / 2**20:.0f} MB"),
        Measurement(f"sweep_large_ms_per_vehicle_n{n}", f"sweep of {n:,} vehicles: wall time per vehicle",
                    1e3 * wall / n, "ms", [1e3 * wall / n], None, AT_MOST,
                    f"{timing['vehicle_steps_per_s']:,.0f} vehicle-steps/s over the flight"),
    ]


CLUSTER_MODULES = ("dask", "distributed")   # the cluster extra (tiltsitl sweep --cluster)


def cluster_installed() -> bool:
    """Whether the cluster extra can be imported here, asked without importing it (seconds otherwise)."""
    try:
        return all(importlib.util.find_spec(name) is not None for name in CLUSTER_MODULES)
    except (ImportError, ValueError):  # a module present in sys.modules as None, or a broken parent
        return False


def cluster_figures(quick: bool) -> list[Measurement]:
    """The dask rows (2 workers over 1, the estimates from them, 10^5 vehicles on local:2), or none and one
    line that says why: a plain ``pip install .`` has no dask, and the bench must still finish."""
    if not cluster_installed():
        print(f"bench: sweep: no cluster rows: {' and '.join(CLUSTER_MODULES)} are not installed "
              f"({cluster_mod.INSTALL_HINT})", file=sys.stderr, flush=True)
        return []
    if quick:  # the code paths, not the numbers: no cluster (its start alone is seconds)
        return []
    scaling, cost = cluster_scaling(4096)
    return scaling + estimates(cost, os.cpu_count() or 1) + large(100_000, duration_s=2.0)


def all_figures(quick: bool) -> list[Measurement]:
    out = end_to_end(64, reps=1) if quick else end_to_end(16384, reps=1)  # minutes on a shared machine: once
    return out + cluster_figures(quick)
