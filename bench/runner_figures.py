"""Figures of the headless runner (``tiltsitl simulate``), on case c's ESO-PD run (20 s at 1 kHz).

Three stages, each in real-time factors (simulated seconds per wall second):
- simulate only (``runner.simulate_run``: reference table, fleet, the core's 50 Hz log);
- simulate + write flight.tlog (``tlog.write_headless``: every message of the headless telemetry);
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

from bench.report import AT_LEAST, Measurement
from tiltsitl import runner
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.reference import mission
from tiltsitl.telemetry import tlog

MISSION = Path(__file__).resolve().parent.parent / "mission" / "case_c.toml"
RUN = "eso"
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
    """Wall seconds of (simulate, simulate + write the tlog, the whole execute) of one repetition, and
    the simulated time the core's log covers (its last row's time, counted by the core)."""
    t0 = time.perf_counter()
    rows, _, _ = runner.simulate_run(run, af)
    t1 = time.perf_counter()
    tlog.write_headless(out_dir / "flight.tlog", rows, motor_max_rad_s=af.motor_max_rad_s)
    t2 = time.perf_counter()
    runner.execute(m, out_dir / "execute", plots=False, progress=io.StringIO())
    return {"wall_s": [t1 - t0, t2 - t0, time.perf_counter() - t2], "logged_s": float(rows[-1, OUT.time_s]),
            "rows": len(rows)}


def headless(reps: int, quick: bool) -> list[Measurement]:
    m, run = _case(quick)
    af = airframe.load(m.airframe_path)
    with tempfile.TemporaryDirectory(prefix="tiltsitl-bench-") as d:
        runner.simulate_run(run, af)  # compiled (or loaded from the cache) before timing
        trials = [_stages(m, run, af, Path(d)) for _ in range(reps)]
    what = f"case c '{RUN}', {run.duration_s:g} s simulated at 1 kHz"
    figures = (("runner_rtf_no_log", "headless runner: simulate only, real-time factor", what),
               ("runner_rtf_with_tlog", "headless runner: simulate + write flight.tlog", what),
               ("runner_rtf_execute", "headless runner: whole run (tlog, read back, metrics)",
                what + ", as `tiltsitl simulate --no-plots`"))
    out = []
    for i, (key, label, note) in enumerate(figures):
        rtf = [run.duration_s / t["wall_s"][i] for t in trials]
        stage = [{"sim_s": run.duration_s, "wall_s": t["wall_s"][i], "logged_s": t["logged_s"], "rows": t["rows"]}
                 for t in trials]
        out.append(Measurement(key, label, statistics.median(rtf), "x", rtf, None, AT_LEAST, note, stage))
    return out
