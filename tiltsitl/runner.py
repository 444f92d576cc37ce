"""Headless runs: ``tiltsitl simulate MISSION --out DIR`` (a mission file or a shipped mission's name).

For each run of a mission: build the vehicle from the airframe and the run's parameters,
check that its loops are stable at the control rate, sample the reference at every control
step, simulate, and write ``flight.tlog`` (the telemetry the vehicle would have sent over the
wire) and ``flight.ulg`` (the same flight as PX4 logs it, for Flight Review, PlotJuggler, pyulog), then compute ``metrics.json`` and the figures with the ground station's metrics and plots
from the float64 rows that log was written from (the log's channels without its float32 rounding).
Several runs: ``DIR/<run>/...`` plus overlay figures in DIR.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiltsitl import core
from tiltsitl.analysis import preflight
from tiltsitl.analysis import results as analysis
from tiltsitl.analysis.results import summary_table
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base.exitcodes import EXIT_OK, EXIT_USAGE
from tiltsitl.base.params import ROW, ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.control import stability
from tiltsitl.reference import mission as mission_mod
from tiltsitl.telemetry import tlog, ulog

TELEMETRY_HZ = 50.0  # rate of the streamed messages in a headless log (docs/files.md: >= 50 Hz)


@dataclass
class RunResult:
    """What one headless run produced."""

    name: str
    out_dir: Path
    metrics: dict
    sim_time_s: float
    wall_time_s: float           # simulation only (not log writing or plotting)
    log_time_s: float            # writing the .tlog and the .ulg
    figures: list[Path] = field(default_factory=list)
    flight: FlightData | None = None   # the full-precision flight the metrics came from

    @property
    def realtime_factor(self) -> float:
        return self.sim_time_s / self.wall_time_s if self.wall_time_s > 0 else float("inf")


def reference_table(run, rate_hz: float) -> np.ndarray:
    """The run's reference sampled at every control step: row j at t = j / rate_hz (``Run.reference_table``)."""
    return run.reference_table(rate_hz)


def simulate_run(run, af, *, telemetry_hz: float = TELEMETRY_HZ,
                 steps: int | None = None) -> tuple[np.ndarray, float, core.Fleet]:
    """Simulate one mission run headless (its first ``steps`` control steps only, when given); returns
    (log rows (R, OUT.size), wall seconds, fleet). Raises ValueError when the loops would be unstable at
    the run's control rate."""
    fleet = core.Fleet.create(af, run.params, pos_ned_m=run.initial.pos_ned_m, quat=run.initial.quat)
    stability.check(fleet.row[0])
    rate = float(fleet.row[0, ROW.CTL_RATE_HZ])
    sp = reference_table(run, rate)
    duration_s = run.duration_s if steps is None else steps / rate
    start = time.perf_counter()
    log = fleet.advance(duration_s, sp, sp_t0=0.0, sp_dt=1.0 / rate, log_hz=telemetry_hz)
    wall = time.perf_counter() - start
    return log[0], wall, fleet


COMPILE_NOTE = "compiling the simulator core (once per install; about 25 s) ..."


def load_kernel(run, af, progress=sys.stderr) -> None:
    """Load the kernel ``run`` needs, or compile it (the first run of an install, or of a variant), before its
    simulation is timed, so that the rate a run reports is the simulation's own; says so when it compiles."""
    cached = core.cached_variants()
    cold = cached is not None and core.kernel_variant(core.parameter_row(af, run.params)[np.newaxis]) not in cached
    if cold:
        print(COMPILE_NOTE, end="", file=progress, flush=True)
    start = time.perf_counter()
    simulate_run(run, af, steps=1)
    if cold:
        print(f" done in {time.perf_counter() - start:.0f} s", file=progress, flush=True)


def execute(mission, out_dir: Path, *, plots: bool = True, only: list[str] | None = None,
            progress=sys.stderr) -> list[RunResult]:
    """Run every run of ``mission`` (or those named in ``only``) and write their folders."""
    af = mission.airframe
    runs = mission.select(only)
    multi = len(mission.runs) > 1
    results = []
    for i, run in enumerate(runs, 1):
        run_dir = out_dir / run.name if multi else out_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        load_kernel(run, af, progress)
        short = preflight_warnings(mission.name, run, af, progress)
        print(f"[{i}/{len(runs)}] {mission.name}/{run.name}: simulating {run.duration_s:g} s ...",
              end="", file=progress, flush=True)
        rows, wall, _ = simulate_run(run, af)
        t0 = time.perf_counter()
        tlog.write_headless(run_dir / "flight.tlog", rows, motor_max_rad_s=af.motor_max_rad_s)
        ulog.write_headless(run_dir / "flight.ulg", rows, af, run.params)   # the same flight for PX4's tools
        log_time = time.perf_counter() - t0
        info = {"mission": mission.name, "run": run.name, "duration_s": run.duration_s, "params": run.params,
                "sim_wall_s": wall, "log_write_s": log_time,
                "realtime_factor": run.duration_s / wall if wall > 0 else None,
                "preflight": [x.as_dict() for x in short]}
        # the same metrics and figures as a flown log (tilt-gcs fly / report), from the float64 rows the
        # log was written from: the log's float32 quaternions floor the attitude error at ~0.03 deg
        a = analysis.analyse(run_dir / "flight.tlog", run_dir, evaluation=run.evaluation,
                             title=f"{mission.name} / {run.name}", plots=plots, info=info,
                             flight=FlightData.from_out_rows(rows), airframe=af)
        res = RunResult(run.name, run_dir, a.metrics, run.duration_s, wall, log_time, a.figures, a.flight)
        print(f" {_rate_text(res.realtime_factor)}", file=progress, flush=True)
        results.append(res)
    if plots and multi and len(results) > 1:
        analysis.overlay({r.name: r for r in results}, out_dir, mission.name)
    if plots and results:
        from tiltsitl.analysis import wrench_figure  # matplotlib loads only when figures are drawn

        wrench_figure.plot_wrench_set(runs, af, out_dir / WRENCH_FIGURE, mission.name)
    return results


WRENCH_FIGURE = "overlay_wrench_set.png"   # the attainable force set and the runs' wanted forces, per mission


def preflight_warnings(mission_name: str, run, af, progress=sys.stderr) -> list:
    """The pre-flight check of ``run`` (``analysis.preflight``): each shortfall of the attainable wrench set
    printed as a warning with its time; returns them."""
    short = preflight.check(run, af)
    for s in short:
        print(f"warning: {mission_name}/{run.name}: more than the rotors can make: {s.text()}", file=progress,
              flush=True)
    return short


def _rate_text(factor: float) -> str:
    """The run's speed as people read it: "340x real time", "0.8x real time" (never "0x")."""
    if factor == float("inf"):
        return "done"
    return f"{factor:,.0f}x real time" if factor >= 10 else f"{factor:.2g}x real time"


def _simulate(args) -> int:
    out_root = Path(args.out)
    table = []
    for path in args.mission:
        try:
            m = mission_mod.load(mission_mod.resolve(path))
            out = out_root / m.name if len(args.mission) > 1 else out_root
            results = execute(m, out, plots=not args.no_plots, only=args.run)
        except (FileError, ParamError, ValueError) as e:
            print(f"tiltsitl simulate: error: {e}", file=sys.stderr)
            return EXIT_USAGE
        table += [(f"{m.name}/{r.name}", r.metrics) for r in results]
    print(summary_table(table))
    print(f"results in {out_root}/")
    return EXIT_OK


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="run mission files headless and write flight.tlog, flight.ulg, metrics.json and figures",
        description="Run one or more mission files headless. Each run writes flight.tlog, flight.ulg (ULog), metrics.json "
                    "and PNG figures; several runs go to DIR/<run>/ with overlay figures in DIR.")
    p.add_argument("mission", nargs="+", metavar="MISSION",
                   help="mission file(s) (TOML) or shipped missions by name, e.g. case_c or mission/case_c.toml")
    p.add_argument("--out", default="out", help="output folder (default: %(default)s)")
    p.add_argument("--run", action="append", help="only this run (repeatable)")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.set_defaults(func=_simulate)
