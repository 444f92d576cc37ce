"""``tiltsitl sweep``: one mission flown by many vehicles whose parameters vary, as batches of the core.

    tiltsitl sweep MISSION.toml [--run NAME ...] --vary NAME=START:STOP:COUNT [--vary ...]
                   [--samples K [--seed S]] --out DIR [--no-plots] [--max-log-mb M]

Each ``--vary`` names a parameter of the registry (``params.py``: the simulated world ``SIM_*`` and
the controller, e.g. ESO_M_B1, CTL_RATE_HZ), in the registry's user units. Without ``--samples`` the
vehicles are the cartesian product of the ranges (``numpy.linspace(START, STOP, COUNT)`` each);
with ``--samples K`` they are K points drawn uniformly from the ranges (whole numbers for integer
parameters) by a generator seeded with ``--seed``, and COUNT may be left out. Every selected run of
the mission (all of them by default) is flown at every point, with the varied values over the run's
own parameters.

The vehicles of one run and one control rate share a setpoint table and form one batch of the core
(``core.Fleet``), chunked so that the 50 Hz logs stay under ``--max-log-mb``; the log feeds the
ground station's metrics (``tiltsitl.analysis.flightlog.FlightData.from_out_rows`` + ``tiltsitl.analysis.metrics.compute``) and is
then dropped. A vehicle whose state diverges (NaN, or |p| above ``DIVERGED_POS_M``) or that ends
the run lying on the ground while its reference is in the air (crashed) is marked unstable; a
diverged one has no metrics. Either is a result, not an error. Beside it, each row carries the
linear prediction of ``control.stability`` (the largest spectral radius of the discrete loops).

Writes ``DIR/results.csv`` (one row per vehicle: run, varied values, stability, metrics),
``DIR/summary.json`` and, unless ``--no-plots``, figures (``sweep_plots.py``). Unknown parameter
names and bad ranges are errors that name the parameter (exit code 2).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tiltsitl import core, runner
from tiltsitl.analysis import flightlog, metrics
from tiltsitl.base import airframe as airframe_mod
from tiltsitl.base.jsonsafe import jsonable
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import ROW, ParamError, lookup
from tiltsitl.base.tomlfile import FileError
from tiltsitl.control import stability
from tiltsitl.reference import mission as mission_mod

LOG_HZ = 50.0                 # sampling of the logs the metrics are computed from (the telemetry rate)
DIVERGED_POS_M = 1e3          # |p| beyond this (m), or any NaN, marks a vehicle unstable
CRASH_CLEARANCE_M = 0.05      # on the ground at the end while the reference is higher than this: crashed
OK, CRASHED, DIVERGED = "ok", "crashed", "diverged"
PROGRESS_SLICE_S = 0.5        # simulated seconds per core call between two progress updates
DEFAULT_MAX_LOG_MB = 256.0    # bound on the 50 Hz logs held at once (one chunk of vehicles)
CSV_NAME, SUMMARY_NAME = "results.csv", "summary.json"


class SweepError(ValueError):
    """A sweep that cannot be run as asked; the message names the parameter or option."""


# --- what varies --------------------------------------------------------------------------------

@dataclass(frozen=True)
class Variation:
    """One parameter's range, in the registry's user units; ``count`` None for Monte-Carlo."""

    name: str
    start: float
    stop: float
    count: int | None
    integer: bool = False

    def grid_values(self) -> np.ndarray:
        values = np.linspace(self.start, self.stop, self.count)
        if self.integer:
            if np.any(values != np.round(values)):
                raise SweepError(f"{self.name} takes whole numbers; {self.start:g}:{self.stop:g}:{self.count} "
                                 f"gives {', '.join(f'{v:g}' for v in values)}")
        return values

    def as_dict(self) -> dict:
        return {"name": self.name, "start": self.start, "stop": self.stop, "count": self.count,
                "unit": lookup(self.name).unit}


def parse_variation(spec: str, monte_carlo: bool = False) -> Variation:
    """``NAME=START:STOP:COUNT`` (COUNT optional with Monte-Carlo) -> Variation, checked against the
    registry: the name exists and is simulated by the core, both ends are in its range."""
    name, sep, rng = spec.partition("=")
    name = name.strip()
    if not sep or not name:
        raise SweepError(f"--vary {spec!r}: expected NAME=START:STOP:COUNT")
    try:
        prm = lookup(name)
    except ParamError as e:
        raise SweepError(f"--vary {spec!r}: {e}") from None
    if not prm.in_row:
        raise SweepError(f"--vary {prm.name}: not a parameter of the simulation core "
                         f"(it only configures the SITL server), so it cannot vary in a sweep")
    parts = rng.split(":")
    if len(parts) not in ((2, 3) if monte_carlo else (3,)):
        form = "START:STOP[:COUNT]" if monte_carlo else "START:STOP:COUNT"
        raise SweepError(f"--vary {prm.name}: expected {prm.name}={form}, got {rng!r}")
    try:
        start, stop = float(parts[0]), float(parts[1])
    except ValueError:
        raise SweepError(f"--vary {prm.name}: START and STOP must be numbers, got {rng!r}") from None
    for value in (start, stop):
        try:
            prm.check(value)
        except ParamError as e:
            raise SweepError(f"--vary {e}") from None
    count = None
    if len(parts) == 3:
        try:
            count = int(parts[2])
        except ValueError:
            raise SweepError(f"--vary {prm.name}: COUNT must be a whole number, got {parts[2]!r}") from None
        if count < 1:
            raise SweepError(f"--vary {prm.name}: COUNT must be at least 1, got {count}")
        if count == 1 and start != stop:
            raise SweepError(f"--vary {prm.name}: COUNT 1 needs START == STOP, got {start:g}:{stop:g}")
    var = Variation(prm.name, start, stop, None if monte_carlo else count, prm.integer)
    if not monte_carlo:
        var.grid_values()  # whole-number check now, with the parameter's name
    return var


def check_distinct(variations: list[Variation]) -> None:
    seen = set()
    for v in variations:
        if v.name in seen:
            raise SweepError(f"--vary {v.name} given twice")
        seen.add(v.name)


def grid(variations: list[Variation]) -> list[dict[str, float]]:
    """Cartesian product of the ranges, the last varying fastest."""
    axes = [v.grid_values() for v in variations]
    return [{v.name: float(x) for v, x in zip(variations, point)} for point in itertools.product(*axes)]


def monte_carlo(variations: list[Variation], samples: int, seed: int) -> list[dict[str, float]]:
    """``samples`` points, each parameter uniform in [min, max] of its range (integers: each whole
    number equally likely), from numpy's default generator seeded with ``seed``."""
    rng = np.random.default_rng(seed)
    columns = {}
    for v in variations:
        lo, hi = min(v.start, v.stop), max(v.start, v.stop)
        if v.integer:
            columns[v.name] = rng.integers(math.ceil(lo), math.floor(hi) + 1, size=samples).astype(float)
        else:
            columns[v.name] = rng.uniform(lo, hi, size=samples)
    return [{name: float(col[i]) for name, col in columns.items()} for i in range(samples)]


# --- the vehicles and their batches --------------------------------------------------------------

@dataclass(frozen=True)
class Vehicle:
    index: int
    run: mission_mod.Run
    varied: dict[str, float]

    @property
    def params(self) -> dict[str, float]:
        return {**self.run.params, **self.varied}

    @property
    def control_rate_hz(self) -> float:
        return float(self.params.get("CTL_RATE_HZ", lookup("CTL_RATE_HZ").default))


def plan(runs: list[mission_mod.Run], points: list[dict[str, float]]) -> list[Vehicle]:
    """Every run at every point, run by run."""
    return [Vehicle(i, run, point) for i, (run, point) in enumerate(itertools.product(runs, points))]


def log_rows(duration_s: float) -> int:
    return int(math.floor(duration_s * LOG_HZ + 1e-9)) + 1


def batches(vehicles: list[Vehicle], max_log_bytes: float) -> list[list[Vehicle]]:
    """Vehicles of one run and one control rate (one setpoint table), in chunks whose logs fit."""
    groups: dict[tuple[str, float], list[Vehicle]] = {}
    for v in vehicles:
        groups.setdefault((v.run.name, v.control_rate_hz), []).append(v)
    out = []
    for group in groups.values():
        per_vehicle = log_rows(group[0].run.duration_s) * OUT.size * 8
        size = max(1, int(max_log_bytes // per_vehicle))
        out += [group[i:i + size] for i in range(0, len(group), size)]
    return out


def slices(n_steps: int, rate_hz: float) -> list[float]:
    """Durations (s) of the core calls for ``n_steps`` control steps: about PROGRESS_SLICE_S each, a whole
    number of log periods, so that the pieces log exactly what one call would."""
    log_every = max(1, int(round(rate_hz / LOG_HZ)))
    per = log_every * max(1, int(round(PROGRESS_SLICE_S * rate_hz / log_every)))
    steps = [per] * (n_steps // per) + ([n_steps % per] if n_steps % per else [])
    return [k / rate_hz for k in steps]


def simulate(af, batch: list[Vehicle], progress: "Progress") -> tuple[core.Fleet, np.ndarray]:
    """Fly one batch; returns (the fleet at the end, logs (N, R, OUT) with unfilled rows dropped)."""
    run, rate = batch[0].run, batch[0].control_rate_hz
    fleet = core.Fleet.create(af, [v.params for v in batch], pos_ned_m=run.initial.pos_ned_m,
                              quat=run.initial.quat)
    sp = runner.reference_table(run, rate)
    logs = []
    for duration in slices(int(round(run.duration_s * rate)), rate):
        logs.append(fleet.advance(duration, sp, sp_t0=0.0, sp_dt=1.0 / rate, log_hz=LOG_HZ, keep_out=False))
        progress.update(len(batch) * duration)
    # rows past a call's last sample stay NaN when the rate is not a multiple of LOG_HZ: drop them
    logs = [lg if not np.isnan(lg[0, -1, OUT.time_s]) else lg[:, ~np.isnan(lg[0, :, OUT.time_s])] for lg in logs]
    return fleet, np.concatenate(logs, axis=1)


def diverged(x: np.ndarray, log: np.ndarray) -> np.ndarray:
    """(N,) True where a vehicle's final state or any logged position is NaN or farther than DIVERGED_POS_M."""
    p = log[:, :, OUT["pos_ned_m"]]
    with np.errstate(invalid="ignore", over="ignore"):
        bad_log = np.any(~np.isfinite(p), axis=(1, 2)) | np.any(np.linalg.norm(p, axis=2) > DIVERGED_POS_M, axis=1)
        far = np.linalg.norm(x[:, STATE["pos_ned_m"]], axis=1) > DIVERGED_POS_M
    return bad_log | np.any(~np.isfinite(x), axis=1) | far


def crashed(log: np.ndarray) -> np.ndarray:
    """(N,) True where the last logged sample lies on the ground while the position reference is above it."""
    last = log[:, -1]
    with np.errstate(invalid="ignore"):
        return (last[:, OUT.on_ground] == 1.0) & (last[:, OUT.sp_pos_ned_m + 2] < -CRASH_CLEARANCE_M)


def outcomes(x: np.ndarray, log: np.ndarray) -> list[str]:
    """OK, CRASHED or DIVERGED for every vehicle of a batch."""
    div, cr = diverged(x, log), crashed(log)
    return [DIVERGED if d else CRASHED if c else OK for d, c in zip(div, cr)]


def predicted_spectral_radius(row: np.ndarray) -> float:
    """The largest spectral radius of the vehicle's discrete axis loops (>= 1: predicted unstable)."""
    rate = float(row[ROW.CTL_RATE_HZ])
    return max(stability.spectral_radius(a, rate) for a in stability.axis_loops(row).values())


def metrics_of(rows: np.ndarray, run: mission_mod.Run) -> dict:
    """The ground station's metrics of one logged flight (OUT rows)."""
    return metrics.compute(flightlog.FlightData.from_out_rows(rows), run.evaluation)


# --- the sweep ----------------------------------------------------------------------------------

@dataclass
class SweepResult:
    rows: list[dict]            # one per vehicle, in plan order
    metric_names: list[str]     # scalar metrics, in the order tiltsitl.analysis.metrics gives them
    wall_s: float
    vehicle_steps: int


def run_sweep(af, vehicles: list[Vehicle], max_log_bytes: float = DEFAULT_MAX_LOG_MB * 2**20,
              progress_stream=None) -> SweepResult:
    """Fly every vehicle (batches of one run and one rate), judge it, and return one row per vehicle;
    the progress bar goes to ``progress_stream`` (default: sys.stderr at call time)."""
    total = sum(v.run.duration_s for v in vehicles)
    progress = Progress(total, "vehicle-s", progress_stream or sys.stderr)
    rows: dict[int, dict] = {}
    metric_names: list[str] = []
    t0 = time.perf_counter()
    for batch in batches(vehicles, max_log_bytes):
        fleet, log = simulate(af, batch, progress)
        for k, (vehicle, result) in enumerate(zip(batch, outcomes(fleet.x, log))):
            m = {} if result == DIVERGED else _scalars(metrics_of(log[k], vehicle.run))
            metric_names += [name for name in m if name not in metric_names]
            rows[vehicle.index] = {"vehicle": vehicle.index, "run": vehicle.run.name, **vehicle.varied,
                                   "outcome": result, "stable": int(result == OK),
                                   "predicted_spectral_radius": predicted_spectral_radius(fleet.row[k]), **m}
    progress.close()
    wall = time.perf_counter() - t0
    steps = sum(int(round(v.run.duration_s * v.control_rate_hz)) for v in vehicles)
    ordered = [rows[v.index] for v in vehicles]
    for r in ordered:
        for name in metric_names:
            r.setdefault(name, math.nan)
    return SweepResult(ordered, metric_names, wall, steps)


def _scalars(m: dict) -> dict:
    """The metrics that fit a table cell (numbers and flags); lists such as window_s stay in metrics.json."""
    return {k: (float(v) if v is not None else math.nan) for k, v in m.items()
            if v is None or isinstance(v, (int, float, np.floating, np.integer))}


# --- output -------------------------------------------------------------------------------------

def write_csv(path: Path, result: SweepResult, variations: list[Variation]) -> None:
    columns = (["vehicle", "run"] + [v.name for v in variations] + ["outcome", "stable", "predicted_spectral_radius"]
               + result.metric_names)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in result.rows:
            w.writerow([_cell(r[c]) for c in columns])


def _cell(v) -> str:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v)


def summary(mission, runs: list[str], variations: list[Variation], result: SweepResult,
            samples: int | None, seed: int | None) -> dict:
    per_run = {}
    for name in runs:
        mine = [r for r in result.rows if r["run"] == name]
        stable = [r for r in mine if r["stable"]]
        stats = {}
        for m in result.metric_names:
            vals = np.array([r[m] for r in stable], dtype=float)
            vals = vals[np.isfinite(vals)]
            if vals.size:
                stats[m] = {"min": float(vals.min()), "median": float(np.median(vals)), "max": float(vals.max())}
        per_run[name] = {"vehicles": len(mine), "unstable": len(mine) - len(stable),
                         "unstable_points": [{v.name: r[v.name] for v in variations} for r in mine if not r["stable"]],
                         "metrics": stats}
    return {
        "mission": str(mission.path), "runs": runs,
        "mode": "monte-carlo" if samples else "grid", "samples": samples, "seed": seed,
        "variations": [v.as_dict() for v in variations],
        "vehicles": len(result.rows), "unstable": sum(1 - r["stable"] for r in result.rows),
        "wall_s": result.wall_s, "vehicle_steps": result.vehicle_steps,
        "vehicle_steps_per_s": result.vehicle_steps / result.wall_s if result.wall_s > 0 else None,
        "per_run": per_run,
    }


class Progress:
    """A one-line progress bar on a stream (stderr), redrawn at most every ``every_s`` seconds."""

    WIDTH = 30

    def __init__(self, total: float, unit: str, stream, every_s: float = 0.25):
        self.total, self.unit, self.stream, self.every_s = max(total, 1e-12), unit, stream, every_s
        self.done, self.t0, self.shown = 0.0, time.perf_counter(), -1.0

    def update(self, amount: float) -> None:
        self.done += amount
        now = time.perf_counter()
        if now - self.shown >= self.every_s or self.done >= self.total:
            self.shown = now
            self._draw(now)

    def _draw(self, now: float) -> None:
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(frac * self.WIDTH)
        elapsed = now - self.t0
        eta = elapsed * (1.0 - frac) / frac if frac > 0 else math.nan
        print(f"\rsweep [{bar:<{self.WIDTH}}] {100 * frac:5.1f}%  {self.done:,.0f}/{self.total:,.0f} {self.unit}"
              f"  {elapsed:.1f} s, {eta:.1f} s left", end="", file=self.stream, flush=True)

    def close(self) -> None:
        if self.shown < 0 or self.done < self.total:
            self._draw(time.perf_counter())
        print(file=self.stream, flush=True)


# --- command line -------------------------------------------------------------------------------

def _selected_runs(mission, names: list[str] | None) -> list:
    if not names:
        return list(mission.runs)
    known = {r.name: r for r in mission.runs}
    missing = [n for n in names if n not in known]
    if missing:
        raise SweepError(f"{mission.path}: no run named {', '.join(missing)}; runs are {', '.join(known)}")
    return [known[n] for n in dict.fromkeys(names)]


def _points(args) -> tuple[list[Variation], list[dict[str, float]]]:
    if not args.vary:
        raise SweepError("nothing to vary: give at least one --vary NAME=START:STOP:COUNT")
    mc = args.samples is not None
    if mc and args.samples < 1:
        raise SweepError(f"--samples must be at least 1, got {args.samples}")
    if not mc and args.seed is not None:
        raise SweepError("--seed only applies with --samples (Monte-Carlo)")
    variations = [parse_variation(s, mc) for s in args.vary]
    check_distinct(variations)
    seed = 0 if args.seed is None else args.seed
    return variations, monte_carlo(variations, args.samples, seed) if mc else grid(variations)


def _overrides(runs: list, variations: list[Variation]) -> list[str]:
    """A varied parameter replaces a run's own value of it: say so (ESO against PID runs varied in CTL_TYPE
    would otherwise silently become the same vehicles)."""
    return [f"--vary {v.name} replaces run {r.name}'s own {v.name} = {r.params[v.name]:g}"
            for r in runs for v in variations if v.name in r.params]


def _sweep(args) -> int:
    try:
        if args.max_log_mb <= 0:
            raise SweepError(f"--max-log-mb must be > 0, got {args.max_log_mb:g}")
        variations, points = _points(args)
        mission = mission_mod.load(args.mission)
        runs = _selected_runs(mission, args.run)
        vehicles = plan(runs, points)
        af = airframe_mod.load(mission.airframe_path)
    except (SweepError, FileError, ParamError) as e:
        print(f"tiltsitl sweep: error: {e}", file=sys.stderr)
        return 2
    for note in _overrides(runs, variations):
        print(f"tiltsitl sweep: note: {note}", file=sys.stderr)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(f"sweep {mission.name}: {len(vehicles)} vehicles ({len(runs)} run(s) x {len(points)} point(s))",
          file=sys.stderr)
    result = run_sweep(af, vehicles, args.max_log_mb * 2**20)
    write_csv(out / CSV_NAME, result, variations)
    doc = summary(mission, [r.name for r in runs], variations, result, args.samples,
                  (0 if args.seed is None else args.seed) if args.samples else None)
    if not args.no_plots:
        from tiltsitl.sweep import plots as sweep_plots  # matplotlib loads only when figures are drawn

        doc["figures"] = [p.name for p in sweep_plots.plot_all(result.rows, variations, doc["runs"], out)]
    (out / SUMMARY_NAME).write_text(json.dumps(jsonable(doc), indent=2) + "\n")
    print(f"{len(vehicles)} vehicles, {doc['unstable']} unstable, {result.wall_s:.1f} s "
          f"({result.vehicle_steps / max(result.wall_s, 1e-9):,.0f} vehicle-steps/s); results in {out}/")
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="fly a mission with many vehicles whose parameters vary (grid or Monte-Carlo)",
        description="Fly a mission with many vehicles at once, varying registry parameters over a grid "
                    "(the cartesian product of every --vary) or by seeded uniform Monte-Carlo sampling "
                    "(--samples). Writes results.csv, summary.json and figures.")
    p.add_argument("mission", help="mission file (TOML), e.g. mission/sweep_inertia.toml")
    p.add_argument("--run", action="append", help="fly only this run of the mission (repeatable; default all)")
    p.add_argument("--vary", action="append", metavar="NAME=START:STOP:COUNT",
                   help="a registry parameter and its range in user units (repeatable); with --samples COUNT "
                        "may be left out and is ignored")
    p.add_argument("--samples", type=int, metavar="K", help="Monte-Carlo: K uniform random points instead of a grid")
    p.add_argument("--seed", type=int, metavar="S", help="seed of the Monte-Carlo sampling (default 0)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--max-log-mb", type=float, default=DEFAULT_MAX_LOG_MB, metavar="M",
                   help="memory for the 50 Hz logs of one chunk of vehicles (default: %(default)g)")
    p.set_defaults(func=_sweep)
