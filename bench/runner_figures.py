"""Figures of the headless runner (``tiltsitl simulate``), on case c's ESO-PD run (20 s at 1 kHz).

Three stages, each in real-time factors (simulated seconds per wall second):
- simulate only (``runner.simulate_run``: reference table, fleet, the core's 50 Hz log);
- simulate + write flight.tlog (``tlog.write_headless``: every message of the headless telemetry);
- simulate + write flight.tlog + flight.ulg (``ulog.write_headless``), side by side with the one before;
- what writing flight.ulg costs as a share of the whole run without it (``tiltsitl simulate --no-plots``
  with the .tlog only: the execute stage less the ULog's time of the same repetition), in CPU time of
  the process (target at most 15 %), and in wall time as a share of simulate + write the .tlog (no
  target: the stricter view);
- the whole run as ``tiltsitl simulate --no-plots`` does it (``runner.execute``: also reading the
  .tlog back and writing metrics.json).
"""

from __future__ import annotations

import dataclasses
import io
import statistics
import tempfile
import time
from pathlib import Path

from bench.report import AT_LEAST, AT_MOST, Measurement
from tiltsitl import runner
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.reference import mission
from tiltsitl.telemetry import tlog, ulog

MISSION = Path(__file__).resolve().parent.parent / "mission" / "case_c.toml"
RUN = "eso"
ULOG_SHARE_MAX_PCT = 15.0   # issue 23: writing the ULog costs at most 15 % of a headless run's time
QUICK_DURATION_S = 2.0


def _case(quick: bool):
    """(mission holding only the benchmarked run, that run), shortened in quick mode."""
    m = mission.load(MISSION)
    run = next(r for r in m.runs if r.name == RUN)
    if quick:
        ev = dataclasses.replace(run.evaluation, window_s=(0.0, None))
        run = dataclasses.replace(run, duration_s=QUICK_DURATION_S, evaluation=ev)
    return dataclasses.replace(m, runs=[run]), run


def _stages(m, run, af, out_dir: Path) -> dict:
    """Wall seconds of (simulate, simulate + write the tlog, the whole execute, simulate + tlog + ulog) of one
    repetition, and the simulated time the core's log covers (its last row's time, counted by the core)."""
    t0 = time.perf_counter()
    rows, _, _ = runner.simulate_run(run, af)
    t1 = time.perf_counter()
    tlog.write_headless(out_dir / "flight.tlog", rows, motor_max_rad_s=af.motor_max_rad_s)
    t2, c2 = time.perf_counter(), time.process_time()
    ulog.write_headless(out_dir / "flight.ulg", rows, af, run.params)
    t_ulog, c_ulog = time.perf_counter() - t2, time.process_time() - c2
    t3, c3 = time.perf_counter(), time.process_time()
    runner.execute(m, out_dir / "execute", plots=False, progress=io.StringIO())
    return {"wall_s": [t1 - t0, t2 - t0, time.perf_counter() - t3, t2 - t0 + t_ulog], "ulog_s": t_ulog,
            "ulog_cpu_s": c_ulog, "execute_cpu_s": time.process_time() - c3,
            "logged_s": float(rows[-1, OUT.time_s]), "rows": len(rows)}


def headless(reps: int, quick: bool) -> list[Measurement]:
    m, run = _case(quick)
    af = airframe.load(m.airframe_path)
    with tempfile.TemporaryDirectory(prefix="tiltsitl-bench-") as d:
        runner.simulate_run(run, af)  # compiled (or loaded from the cache) before timing
        trials = [_stages(m, run, af, Path(d)) for _ in range(reps)]
    what = f"case c '{RUN}', {run.duration_s:g} s simulated at 1 kHz"
    figures = (("runner_rtf_no_log", "headless runner: simulate only, real-time factor", what),
               ("runner_rtf_with_tlog", "headless runner: simulate + write flight.tlog", what),
               ("runner_rtf_execute", "headless runner: whole run (tlog, ulog, read back, metrics)",
                what + ", as `tiltsitl simulate --no-plots`"),
               ("runner_rtf_with_tlog_ulog", "headless runner: simulate + write flight.tlog + flight.ulg", what))
    out = []
    for i, (key, label, note) in enumerate(figures):
        rtf = [run.duration_s / t["wall_s"][i] for t in trials]
        stage = [{"sim_s": run.duration_s, "wall_s": t["wall_s"][i], "logged_s": t["logged_s"], "rows": t["rows"]}
                 for t in trials]
        out.append(Measurement(key, label, statistics.median(rtf), "x", rtf, None, AT_LEAST, note, stage))
    # CPU seconds of this process (a loaded machine stretches wall time, not these), the same repetition's
    share = [100.0 * t["ulog_cpu_s"] / (t["execute_cpu_s"] - t["ulog_cpu_s"]) for t in trials]
    out.append(Measurement("runner_ulog_share_pct", "headless runner: writing flight.ulg, CPU share of a run with "
                           "the .tlog only", statistics.median(share), "%", share, ULOG_SHARE_MAX_PCT, AT_MOST,
                           what + ", the whole run as `tiltsitl simulate --no-plots`, CPU time",
                           [{"ulog_cpu_s": t["ulog_cpu_s"], "run_without_ulog_cpu_s": t["execute_cpu_s"] - t["ulog_cpu_s"]}
                            for t in trials]))
    strict = [100.0 * t["ulog_s"] / t["wall_s"][1] for t in trials]
    out.append(Measurement("runner_ulog_share_of_sim_tlog_pct", "headless runner: writing flight.ulg, share of "
                           "simulate + write flight.tlog", statistics.median(strict), "%", strict, None, AT_MOST, what,
                           [{"ulog_s": t["ulog_s"], "sim_and_tlog_s": t["wall_s"][1]} for t in trials]))
    return out
