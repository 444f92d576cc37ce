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
from tiltsitl.base.layout import CTRL, OUT
from tiltsitl.base.params import ROW, ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.control import stability, user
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
    controller = user.of_run(run)
    fleet = core.Fleet.create(af, run.params, pos_ned_m=run.initial.pos_ned_m, quat=run.initial.quat,
                              controller=controller)
    if controller is None:   # the built-in loops' discrete-time stability (a user's law is the user's)
        stability.check(fleet.row[0])
    rate = float(fleet.row[0, ROW.CTL_RATE_HZ])
    sp = reference_table(run, rate)
    duration_s = run.duration_s if steps is None else steps / rate
    start = time.perf_counter()
    log = fleet.advance(duration_s, sp, sp_t0=0.0, sp_dt=1.0 / rate, log_hz=telemetry_hz)
    wall = time.perf_counter() - start
    return log[0], wall, fleet


def simulate_python(run, af, *, telemetry_hz: float = TELEMETRY_HZ,
                    steps: int | None = None) -> tuple[np.ndarray, float, core.Fleet]:
    """``simulate_run`` with the run's user controller run as Python at the control rate (``--python``: for a
    law numba cannot compile). The kernel flies a compiled relay (control/user.py) whose wrench this loop
    writes before each step, and which leaves the applied wrench for the Python ``observe`` after it. The
    controller sees the true state (the compiled path flies the sensors and the estimator)."""
    ctl = user.load(run.controller, compiled=False)
    fleet = core.Fleet.create(af, run.params, pos_ned_m=run.initial.pos_ned_m, quat=run.initial.quat, controller=ctl)
    if int(fleet.row[0, ROW.SIM_SENS_PRESET]) != 0:
        raise ValueError("--python: the Python controller sees the true state; fly SIM_SENS_PRESET 0, or the "
                         "compiled controller (without --python) with the sensors")
    rate = float(fleet.row[0, ROW.CTL_RATE_HZ])
    dt, sp = 1.0 / rate, reference_table(run, rate)
    n = int(round(run.duration_s * rate)) if steps is None else steps
    every = max(1, int(round(rate / telemetry_hz)))
    step = fleet.stepper(sp, dt)
    x, c, row = fleet.x[0], fleet.c[0], fleet.row[0]
    state, airframe = x[:user.STATE_SIZE], row[:user.AIRFRAME_SIZE]
    params = row[ROW.ctl_param:ROW.ctl_param + user.CTL_PARAM_SLOTS]
    relay = c[CTRL.ctl_mem:CTRL.ctl_mem + 2 * user.WRENCH_SIZE]
    wrench, applied = relay[:user.WRENCH_SIZE], relay[user.WRENCH_SIZE:]
    memory, control, observe, last = np.zeros(user.MEMORY_SIZE), ctl.py_control, ctl.py_observe, len(sp) - 1
    log = np.empty(((n + every - 1) // every, OUT.size))
    start = time.perf_counter()
    for k in range(n):
        t = k * dt
        control(t, state, sp[k if k < last else last], dt, airframe, params, memory, wrench)
        before = state.copy()
        step()
        observe(t, before, dt, airframe, params, memory, applied)
        if k % every == 0:
            log[k // every] = fleet.out[0]
    return log, time.perf_counter() - start, fleet


COMPILE_NOTE = "compiling the simulator core (once per install; about 25 s) ..."


def load_kernel(run, af, progress=sys.stderr, python: bool = False) -> None:
    """Load the kernel ``run`` needs, or compile it (the first run of an install, or of a variant), before its
    simulation is timed, so that the rate a run reports is the simulation's own; says so when it compiles."""
    cached = core.cached_variants()
    cold = cached is not None and core.kernel_variant(core.parameter_row(af, run.params)[np.newaxis]) not in cached
    if cold:
        print(COMPILE_NOTE, end="", file=progress, flush=True)
    start = time.perf_counter()
    (simulate_python if python else simulate_run)(run, af, steps=1)
    if cold:
        print(f" done in {time.perf_counter() - start:.0f} s", file=progress, flush=True)


def execute(mission, out_dir: Path, *, plots: bool = True, only: list[str] | None = None,
            progress=sys.stderr, python: bool = False) -> list[RunResult]:
    """Run every run of ``mission`` (or those named in ``only``) and write their folders; with ``python`` its
    runs' user controllers run as Python (``simulate_python``)."""
    af = mission.airframe
    runs = mission.select(only)
    multi = len(mission.runs) > 1
    results = []
    for i, run in enumerate(runs, 1):
        run_dir = out_dir / run.name if multi else out_dir
        run_dir.mkdir(parents=True, exist_ok=True)
        load_kernel(run, af, progress, python)
        short = preflight_warnings(mission.name, run, af, progress)
        print(f"[{i}/{len(runs)}] {mission.name}/{run.name}: simulating {run.duration_s:g} s ...",
              end="", file=progress, flush=True)
        rows, wall, fleet = (simulate_python if python else simulate_run)(run, af)
        t0 = time.perf_counter()
        tlog.write_headless(run_dir / "flight.tlog", rows, motor_max_rad_s=af.motor_max_rad_s)
        ulog.write_headless(run_dir / "flight.ulg", rows, af, run.params)   # the same flight for PX4's tools
        log_time = time.perf_counter() - t0
        info = {"mission": mission.name, "run": run.name, "duration_s": run.duration_s, "params": run.params,
                "sim_wall_s": wall, "log_write_s": log_time,
                "realtime_factor": run.duration_s / wall if wall > 0 else None,
                "preflight": [x.as_dict() for x in short], **_controller_info(run, fleet, python)}
        if info.get("controller", {}).get("fault_s") is not None:
            print(f" the controller gave NaN/inf at {info['controller']['fault_s']:.3f} s: motors stopped ...",
                  end="", file=progress, flush=True)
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


def _controller_info(run, fleet: core.Fleet, python: bool) -> dict:
    """metrics.json's word on a user controller: its spec, how it ran, and when it gave NaN or inf (its
    vehicle's motors stopped then: the run shows the fall)."""
    if run.controller is None:
        return {}
    fault = bool(fleet.faulted()[0])
    return {"controller": {"spec": run.controller, "name": fleet.controller.name, "python": python,
                           "fault_s": float(fleet.c[0, CTRL.ctl_fault_s]) if fault else None}}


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


def _loader(args):
    """How the mission's controllers load: compiled, or as Python with --python."""
    return lambda spec, base=None: user.load(spec, base, compiled=not args.python)


def _controller_spec(args) -> str | None:
    if args.python and not args.controller:
        raise ValueError("--python runs a user controller as Python: it needs --controller FILE")
    return _loader(args)(args.controller).spec if args.controller else None


def _simulate(args) -> int:
    out_root = Path(args.out)
    table = []
    for path in args.mission:
        try:
            controller = _controller_spec(args)   # loaded before the mission's [params] name its parameters
            m = mission_mod.load(mission_mod.resolve(path), controllers=_loader(args)).flown_by(controller)
            out = out_root / m.name if len(args.mission) > 1 else out_root
            results = execute(m, out, plots=not args.no_plots, only=args.run, python=args.python)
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
    user.add_argument(p)
    p.set_defaults(func=_simulate)
