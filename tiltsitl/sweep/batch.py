"""``tiltsitl sweep``: one mission flown by many vehicles whose parameters vary, as batches of the core,
here or on a dask.distributed cluster.

    tiltsitl sweep MISSION.toml [--run NAME ...] --vary NAME=START:STOP:COUNT [--vary ...]
                   [--samples K [--seed S]] --out DIR [--cluster tcp://HOST:PORT | local:W] [--chunk N]
                   [--yes] [--no-plots] [--max-log-mb M]
    tiltsitl sweep --resume DIR [--cluster ...] [--no-plots]

Each ``--vary`` names a parameter of the registry (``params.py``: the simulated world ``SIM_*`` and
the controller, e.g. ESO_M_B1, CTL_RATE_HZ), in the registry's user units. Without ``--samples`` the
vehicles are the cartesian product of the ranges (``numpy.linspace(START, STOP, COUNT)`` each);
with ``--samples K`` they are K points drawn uniformly from the ranges (whole numbers for integer
parameters), point i from counter block i of a Philox generator seeded with ``--seed``, and COUNT may
be left out. Every selected run of the mission (all of them by default) is flown at every point, with
the varied values over the run's own parameters. More than MAX_VEHICLES vehicles need ``--yes``.

The vehicles of one run and one control rate share a setpoint table; they fly in chunks (one batch
of the core each: ``--chunk``, or LOCAL_CHUNK here, or sized from the cluster's measured task
overhead), each in slices of FLIGHT_SLICE_S whose 50 Hz log rows are folded into the in-flight
metrics (``inflight.py``: exactly ``tiltsitl.analysis.metrics.compute`` on the whole log) and
dropped. A vehicle whose state diverges (NaN, or |p| above ``DIVERGED_POS_M``) or that ends the run
lying on the ground while its reference is in the air (crashed) is marked unstable; a diverged one has
no metrics. Either is a result, not an error. Beside it, each row carries the linear prediction of
``control.stability`` (the largest spectral radius of the discrete loops).

Writes ``DIR/sweep.json`` (the plan), ``DIR/parts/`` (a CSV part per chunk, as it finishes: see
``parts.py``; ``--resume DIR`` flies only the chunks missing there), then ``DIR/results.csv`` (one
row per vehicle: run, varied values, stability, metrics), ``DIR/summary.json`` (the same bytes
wherever the chunks flew), ``DIR/timing.json`` and, unless ``--no-plots``, figures (``plots.py``).
Unknown parameter names, bad ranges and a cluster that cannot take the sweep are errors that name
what is wrong (exit code 2); vehicles that could not be flown are named and make the exit code 1.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import statistics
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from tiltsitl import core, runner
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.base.jsonsafe import jsonable
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import ROW, ParamError, lookup
from tiltsitl.base.tomlfile import FileError
from tiltsitl.control import stability
from tiltsitl.reference import mission as mission_mod
from tiltsitl.sweep import cluster as cluster_mod
from tiltsitl.sweep import inflight, parts
from tiltsitl.sweep.inflight import InFlight

LOG_HZ = 50.0                 # sampling of the logs the metrics are computed from (the telemetry rate)
DIVERGED_POS_M = 1e3          # |p| beyond this (m), or any NaN, marks a vehicle unstable
CRASH_CLEARANCE_M = 0.05      # on the ground at the end while the reference is higher than this: crashed
OK, CRASHED, DIVERGED, FAILED = "ok", "crashed", "diverged", "failed"  # FAILED: could not be flown
FLIGHT_SLICE_S = 0.1          # simulated seconds per core call: the log held at once is 5 rows per vehicle
DEFAULT_MAX_LOG_MB = 256.0    # bound on the 50 Hz slice logs held at once (one chunk of vehicles)
LOCAL_CHUNK = 16384           # vehicles per chunk here: one batch for the numba threads, a part every ~20 s
MAX_VEHICLES = 100_000        # a sweep larger than this needs --yes
WARM_S = 0.05                 # simulated seconds of the small batch that times a cluster worker
TIMING_NAME = "timing.json"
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


def monte_carlo(variations: list[Variation], samples: int, seed: int, start: int = 0) -> list[dict[str, float]]:
    """Points ``start`` .. ``samples`` - 1, each parameter uniform in [min, max] of its range (integers:
    each whole number equally likely). Point i's values come from counter block i of a Philox
    generator keyed with ``seed`` (one block, four 64-bit words, per four parameters): they depend on
    the seed and i alone, never on how many points there are or how they are chunked."""
    blocks = max(1, math.ceil(len(variations) / 4))
    gen = np.random.Philox(key=seed)
    gen.advance(start * blocks)
    n = max(samples - start, 0)
    words = gen.random_raw(size=n * blocks * 4).reshape(n, blocks * 4)
    u = (words >> np.uint64(11)).astype(float) * 2.0**-53  # 53 random bits: uniform in [0, 1)
    columns = {}
    for j, v in enumerate(variations):
        lo, hi = min(v.start, v.stop), max(v.start, v.stop)
        if v.integer:
            first, last = math.ceil(lo), math.floor(hi)
            columns[v.name] = np.minimum(first + np.floor(u[:, j] * (last - first + 1)), last)
        else:
            columns[v.name] = lo + (hi - lo) * u[:, j]
    return [{name: float(col[i]) for name, col in columns.items()} for i in range(n)]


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


@dataclass(frozen=True)
class Chunk:
    """Vehicles of one run and one control rate (one batch of the core): the unit of work, of
    output (one part) and of resumption."""

    id: int
    vehicles: tuple[Vehicle, ...]

    def describe(self) -> str:
        first, last = self.vehicles[0].index, self.vehicles[-1].index
        return f"chunk {self.id} (vehicles {first}..{last}, run {self.vehicles[0].run.name})"


def chunks(vehicles: list[Vehicle], size: int) -> list[Chunk]:
    """The vehicles grouped by run and control rate (one setpoint table each), ``size`` at most per
    chunk, numbered in order."""
    groups: dict[tuple[str, float], list[Vehicle]] = {}
    for v in vehicles:
        groups.setdefault((v.run.name, v.control_rate_hz), []).append(v)
    out: list[Chunk] = []
    for group in groups.values():
        out += [Chunk(len(out) + k, tuple(group[i:i + size])) for k, i in enumerate(range(0, len(group), size))]
    return out


def memory_chunk(max_log_bytes: float) -> int:
    """The most vehicles whose slice logs (FLIGHT_SLICE_S at LOG_HZ, OUT rows) fit ``max_log_bytes``."""
    rows = math.ceil(FLIGHT_SLICE_S * LOG_HZ) + 1
    return max(1, int(max_log_bytes // (rows * OUT.size * 8)))


def slices(n_steps: int, rate_hz: float) -> list[float]:
    """Durations (s) of the core calls for ``n_steps`` control steps: about FLIGHT_SLICE_S each, a whole
    number of log periods, so that the pieces log exactly what one call would."""
    log_every = max(1, int(round(rate_hz / LOG_HZ)))
    per = log_every * max(1, int(round(FLIGHT_SLICE_S * rate_hz / log_every)))
    steps = [per] * (n_steps // per) + ([n_steps % per] if n_steps % per else [])
    return [k / rate_hz for k in steps]


def fly(af, batch: list[Vehicle], progress=None, on_slice=None) -> tuple[core.Fleet, list[str], InFlight]:
    """Fly one batch (one run, one control rate) in slices of about FLIGHT_SLICE_S, folding each slice's
    log into the in-flight metrics and dropping it; returns (the fleet at the end, outcomes, metrics).
    ``progress(vehicle_seconds)`` is called after every slice, ``on_slice(log)`` sees every slice."""
    run, rate = batch[0].run, batch[0].control_rate_hz
    fleet = fleet_of(af, batch)
    sp = runner.reference_table(run, rate)
    durations = slices(int(round(run.duration_s * rate)), rate)
    times = inflight.call_times(durations, rate, LOG_HZ)
    acc = InFlight(run.evaluation, inflight.Schedule.of(run.evaluation, np.concatenate(times), sp, 1.0 / rate),
                   fleet.n)
    bad, last = np.zeros(fleet.n, dtype=bool), None
    for duration, t in zip(durations, times):
        log = fleet.advance(duration, sp, sp_t0=0.0, sp_dt=1.0 / rate, log_hz=LOG_HZ, keep_out=False)
        log = log[:, :len(t)]  # rows past a call's last sample stay NaN when the rate is not a multiple of LOG_HZ
        bad |= diverged_log(log)
        acc.fold(log)
        last = log[:, -1].copy()
        if on_slice is not None:
            on_slice(log)
        del log  # before the next slice's log is allocated: one slice in memory at a time
        if progress is not None:
            progress(len(batch) * duration)
    div = bad | diverged_state(fleet.x)
    cr = crashed_last(last)
    return fleet, [DIVERGED if d else CRASHED if c else OK for d, c in zip(div, cr)], acc


def parameter_rows(af, batch: list[Vehicle]) -> np.ndarray:
    """(N, ROW) the core's parameter rows of vehicles of one run: core.parameter_row of the run's own
    parameters, with each varied column set for all at once (a row is every parameter times its scale,
    so the rows are those of parameter_row per vehicle; the values were checked by parse_variation)."""
    run = batch[0].run
    rows = np.tile(core.parameter_row(af, run.params), (len(batch), 1))
    for name in dict.fromkeys(k for v in batch for k in v.varied):
        prm = lookup(name)
        which = [i for i, v in enumerate(batch) if name in v.varied]  # the others keep the run's value
        rows[which, getattr(ROW, prm.name)] = np.array([batch[i].varied[name] for i in which], dtype=float) * prm.scale
    rows[:, ROW.noise_index] = [v.index for v in batch]   # its sensor noise, whatever the chunk
    return rows


def fleet_of(af, batch: list[Vehicle]) -> core.Fleet:
    """The fleet of vehicles of one run, at the run's initial pose (what core.Fleet.create builds)."""
    run = batch[0].run
    x0, c0 = core.initial_state(run.initial.pos_ned_m, run.initial.quat)
    n = len(batch)
    return core.Fleet(af, np.tile(x0, (n, 1)), np.tile(c0, (n, 1)), parameter_rows(af, batch))


def diverged_log(log: np.ndarray) -> np.ndarray:
    """(N,) True where any logged position (N, R, OUT) is NaN or farther than DIVERGED_POS_M."""
    p = log[:, :, OUT["pos_ned_m"]]
    with np.errstate(invalid="ignore", over="ignore"):
        return np.any(~np.isfinite(p), axis=(1, 2)) | np.any(np.linalg.norm(p, axis=2) > DIVERGED_POS_M, axis=1)


def diverged_state(x: np.ndarray) -> np.ndarray:
    """(N,) True where a final state is NaN or its position farther than DIVERGED_POS_M."""
    with np.errstate(invalid="ignore", over="ignore"):
        far = np.linalg.norm(x[:, STATE["pos_ned_m"]], axis=1) > DIVERGED_POS_M
    return np.any(~np.isfinite(x), axis=1) | far


def diverged(x: np.ndarray, log: np.ndarray) -> np.ndarray:
    """(N,) True where a vehicle's final state or any logged position is NaN or farther than DIVERGED_POS_M."""
    return diverged_log(log) | diverged_state(x)


def crashed_last(last: np.ndarray) -> np.ndarray:
    """(N,) True where the last logged sample (N, OUT) lies on the ground while the position reference is above it."""
    with np.errstate(invalid="ignore"):
        return (last[:, OUT.on_ground] == 1.0) & (last[:, OUT.sp_pos_ned_m + 2] < -CRASH_CLEARANCE_M)


def crashed(log: np.ndarray) -> np.ndarray:
    """(N,) True where the last logged sample lies on the ground while the position reference is above it."""
    return crashed_last(log[:, -1])


def outcomes(x: np.ndarray, log: np.ndarray) -> list[str]:
    """OK, CRASHED or DIVERGED for every vehicle of a batch."""
    div, cr = diverged(x, log), crashed(log)
    return [DIVERGED if d else CRASHED if c else OK for d, c in zip(div, cr)]


def predicted_spectral_radius(row: np.ndarray) -> float:
    """The largest spectral radius of the vehicle's discrete axis loops (>= 1: predicted unstable)."""
    return float(stability.worst_spectral_radii(row[None, :])[0])


# --- one chunk, wherever it flies ---------------------------------------------------------------

@dataclass
class ChunkResult:
    chunk_id: int
    rows: list[dict]        # one per vehicle of the chunk, in its order
    failures: list[dict]    # vehicles that could not be flown: their index, run, varied values, error
    vehicle_steps: int
    wall_s: float
    note: str | None = None   # the batch failed and its vehicles flew one by one: why


def vehicle_steps(vehicles) -> int:
    return sum(int(round(v.run.duration_s * v.control_rate_hz)) for v in vehicles)


def fly_rows(af, vehicles: list[Vehicle], progress=None) -> list[dict]:
    """Fly vehicles of one run and rate as one batch: one result row each."""
    fleet, results, acc = fly(af, vehicles, progress)
    rho = stability.worst_spectral_radii(fleet.row)
    return [{"vehicle": v.index, "run": v.run.name, **v.varied, "outcome": result, "stable": int(result == OK),
             "predicted_spectral_radius": float(rho[k]),
             **({} if result == DIVERGED else _scalars(acc.metrics_of(k)))}
            for k, (v, result) in enumerate(zip(vehicles, results))]


def fly_chunk(af, chunk: Chunk, progress=None) -> ChunkResult:
    """Fly a chunk. Should the batch raise, every vehicle flies alone, so that the ones that fail are
    named (with their parameters) and the others still count."""
    t0 = time.perf_counter()
    vehicles = list(chunk.vehicles)
    try:
        rows, failures, note = fly_rows(af, vehicles, progress), [], None
    except Exception as batch_error:  # noqa: BLE001  which vehicle? each alone tells
        rows, failures = [], []
        note = f"{chunk.describe()} failed as one batch ({type(batch_error).__name__}: {batch_error}); flown vehicle by vehicle"
        for v in vehicles:
            try:
                rows += fly_rows(af, [v])
            except Exception as e:  # noqa: BLE001  a result of the sweep, reported with the vehicle
                failures.append({"vehicle": v.index, "run": v.run.name, **v.varied,
                                 "error": f"{type(e).__name__}: {e}"})
                rows.append({"vehicle": v.index, "run": v.run.name, **v.varied, "outcome": FAILED, "stable": 0,
                             "predicted_spectral_radius": math.nan})
    return ChunkResult(chunk.id, rows, failures, vehicle_steps(vehicles), time.perf_counter() - t0, note)


def fly_chunk_on_worker(af, chunk: Chunk) -> ChunkResult:
    """fly_chunk on a cluster worker: the core on one thread (the cluster's parallelism is its workers)."""
    numba.set_num_threads(1)
    return fly_chunk(af, chunk)


def warm_worker(af) -> float:
    """On a worker: load the compiled core (once per process), then time a small batch; returns
    vehicle-steps per second."""
    numba.set_num_threads(1)
    fleet = core.Fleet.create(af, {}, n=core.PARALLEL_MIN_VEHICLES)
    sp = core.hold_setpoint((0.0, 0.0, -1.0))
    fleet.advance(0.01, sp)
    t0 = time.perf_counter()
    fleet.advance(WARM_S, sp)
    return fleet.n * WARM_S * float(fleet.row[0, ROW.CTL_RATE_HZ]) / (time.perf_counter() - t0)


def _scalars(m: dict) -> dict:
    """The metrics that fit a table cell (numbers and flags); lists such as window_s stay in metrics.json."""
    return {k: (float(v) if v is not None else math.nan) for k, v in m.items()
            if v is None or isinstance(v, (int, float, np.floating, np.integer))}


# --- the sweep ----------------------------------------------------------------------------------

@dataclass
class SweepResult:
    rows: list[dict]            # one per vehicle, in plan order
    metric_names: list[str]     # scalar metrics, in the order tiltsitl.analysis.metrics gives them
    wall_s: float
    vehicle_steps: int
    failures: list[dict]
    chunks_flown: int = 0


def run_sweep(af, chunk_list: list[Chunk], out: Path, client=None, progress_stream=None) -> SweepResult:
    """Fly the chunks not yet in ``out`` (here, or on the cluster of ``client``), writing each one's
    part as it arrives, then merge every part; the progress bar goes to ``progress_stream`` (stderr)."""
    done = parts.finished_chunks(out)
    todo = [c for c in chunk_list if c.id not in done]
    stream = progress_stream or sys.stderr
    progress = Progress(sum(len(c.vehicles) for c in chunk_list), "vehicles", stream,
                        already=sum(len(c.vehicles) for c in chunk_list if c.id in done))
    failures: list[dict] = []
    t0 = time.perf_counter()

    def finished(result: ChunkResult) -> None:
        parts.write_part(out, result.chunk_id, result.rows)
        if result.note:
            print(f"\ntiltsitl sweep: warning: {result.note}", file=stream)
        for f in result.failures:
            failures.append(f)
            varied = ", ".join(f"{k}={v:g}" for k, v in f.items() if k not in ("vehicle", "run", "error"))
            print(f"\ntiltsitl sweep: vehicle {f['vehicle']} (run {f['run']}, {varied}) failed: {f['error']}",
                  file=stream)

    def lost(chunk: Chunk, error: BaseException) -> None:
        failures.extend({"vehicle": v.index, "run": v.run.name, **v.varied,
                         "error": f"{chunk.describe()} lost: {type(error).__name__}: {error}"} for v in chunk.vehicles)
        print(f"\ntiltsitl sweep: {chunk.describe()} could not be run: {error}; --resume {out} runs it again",
              file=stream)

    if client is None:
        for chunk in todo:
            duration = chunk.vehicles[0].run.duration_s
            finished(fly_chunk(af, chunk, lambda vehicle_s: progress.update(vehicle_s / duration)))
    else:
        cluster_mod.run(client, fly_chunk_on_worker, af, todo,
                        lambda r: (finished(r), progress.update(len(r.rows))), lost)
    progress.close()
    wall = time.perf_counter() - t0
    complete = [c.id for c in chunk_list if parts.part_path(out, c.id).is_file()]
    rows = parts.read_parts(out, complete)
    names = [k for k in inflight.METRIC_KEYS if any(k in r for r in rows)]
    return SweepResult(rows, names, wall, vehicle_steps(v for c in todo for v in c.vehicles), failures, len(todo))


# --- output -------------------------------------------------------------------------------------

def write_csv(path: Path, result: SweepResult, variations: list[Variation]) -> None:
    columns = (["vehicle", "run"] + [v.name for v in variations] + ["outcome", "stable", "predicted_spectral_radius"]
               + result.metric_names)
    parts.write_rows(path, columns, result.rows)


def summary(mission, runs: list[str], variations: list[Variation], result: SweepResult,
            samples: int | None, seed: int | None, steps: int) -> dict:
    """What the sweep found, from its rows alone (no times: a cluster's summary is the local one's)."""
    per_run = {}
    for name in runs:
        mine = [r for r in result.rows if r["run"] == name]
        stable = [r for r in mine if r["stable"]]
        stats = {}
        for m in result.metric_names:
            vals = np.array([r.get(m, math.nan) for r in stable], dtype=float)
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
        "failed": sum(r["outcome"] == FAILED for r in result.rows),
        "vehicle_steps": steps,
        "per_run": per_run,
    }


class Progress:
    """A one-line progress bar on a stream (stderr): done, rate and time left, redrawn at most every
    ``every_s`` seconds. ``already`` counts as done but not in the rate (a resumed sweep's parts)."""

    WIDTH = 30

    def __init__(self, total: float, unit: str, stream, every_s: float = 0.25, already: float = 0.0):
        self.total, self.unit, self.stream, self.every_s = max(total, 1e-12), unit, stream, every_s
        self.done, self.already, self.t0, self.shown = already, already, time.perf_counter(), -1.0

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
        rate = (self.done - self.already) / elapsed if elapsed > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else math.nan
        print(f"\rsweep [{bar:<{self.WIDTH}}] {100 * frac:5.1f}%  {self.done:,.0f}/{self.total:,.0f} {self.unit}"
              f"  {rate:,.1f}/s  {elapsed:.1f} s, {eta:.1f} s left", end="", file=self.stream, flush=True)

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


PLAN_KEYS = ("mission", "run", "vary", "samples", "seed", "max_log_mb", "chunk")


def _plan_args(args) -> None:
    """--resume DIR: the plan's options in ``args`` (given again on the command line: an error)."""
    if args.out is not None:
        raise SweepError("--resume DIR writes to DIR: leave --out out")
    saved = parts.read_plan(Path(args.resume))
    given = [k for k in PLAN_KEYS if k != "max_log_mb" and getattr(args, k) not in (None, [])]
    if given:
        raise SweepError(f"--resume takes the sweep as planned in {args.resume}/{parts.PLAN_NAME}; "
                         f"leave out {', '.join('--' + k.replace('_', '-') if k != 'mission' else 'MISSION' for k in given)}")
    for k in PLAN_KEYS:
        setattr(args, k, saved[k])
    args.out = args.resume


def _cluster_facts(client, af, stream) -> dict:
    """Check every worker's tiltsitl (ClusterError if one differs), load the compiled core on each
    (once per worker process), and time the core and an empty task there."""
    threads = cluster_mod.check_workers(client)
    rates = client.run(warm_worker, af)
    facts = {"workers": len(rates), "threads": threads,
             "vehicle_steps_per_s_per_thread": statistics.median(rates.values()),
             "task_overhead_s": cluster_mod.task_overhead_s(client)}
    print(f"cluster {client.scheduler.address}: {len(rates)} worker(s), {threads} thread(s), "
          f"{facts['vehicle_steps_per_s_per_thread']:,.0f} vehicle-steps/s per thread, "
          f"{1e3 * facts['task_overhead_s']:.1f} ms per task", file=stream)
    return facts


def _chunk_size(args, facts: dict | None, vehicles: list[Vehicle]) -> int:
    """--chunk; here LOCAL_CHUNK; on a cluster from its measured overhead; at most what memory allows."""
    cap = memory_chunk(args.max_log_mb * 2**20)
    if args.chunk is not None:
        return args.chunk
    if facts is None:
        return min(LOCAL_CHUNK, cap)
    vehicle_s = vehicle_steps(vehicles) / len(vehicles) / facts["vehicle_steps_per_s_per_thread"]
    return cluster_mod.chunk_size(facts["task_overhead_s"], vehicle_s, len(vehicles), facts["threads"], cap)


def _sweep(args) -> int:
    stream = sys.stderr
    try:
        if args.resume is not None:
            _plan_args(args)
        elif args.out is None:
            raise SweepError("--out DIR is needed (or --resume DIR)")
        if args.mission is None:
            raise SweepError("MISSION is needed: the mission file to fly")
        if args.max_log_mb <= 0:
            raise SweepError(f"--max-log-mb must be > 0, got {args.max_log_mb:g}")
        if args.chunk is not None and args.chunk < 1:
            raise SweepError(f"--chunk must be at least 1, got {args.chunk}")
        if args.cluster is not None:
            cluster_mod.parse_address(args.cluster)
        variations, points = _points(args)
        mission = mission_mod.load(mission_mod.resolve(args.mission))
        runs = _selected_runs(mission, args.run)
        vehicles = plan(runs, points)
        if len(vehicles) > MAX_VEHICLES and not args.yes and args.resume is None:
            raise SweepError(f"this sweep makes {len(vehicles):,} vehicles ({len(runs)} run(s) x {len(points):,} "
                             f"point(s)), more than {MAX_VEHICLES:,}: add --yes to fly them")
        af = mission.airframe
    except (SweepError, FileError, ParamError, parts.PartsError, ValueError) as e:
        print(f"tiltsitl sweep: error: {e}", file=stream)
        return EXIT_USAGE
    for note in _overrides(runs, variations):
        print(f"tiltsitl sweep: note: {note}", file=stream)
    out = Path(args.out)
    print(f"sweep {mission.name}: {len(vehicles)} vehicles ({len(runs)} run(s) x {len(points)} point(s))",
          file=stream)
    try:
        with cluster_mod.connect(args.cluster) if args.cluster else contextlib.nullcontext() as client:
            facts = _cluster_facts(client, af, stream) if client is not None else None
            args.chunk = _chunk_size(args, facts, vehicles)
            print(f"{len(vehicles)} vehicles in chunks of {args.chunk}", file=stream)
            if args.resume is None:
                parts.clear(out)
                parts.write_plan(out, {k: (str(Path(args.mission).resolve()) if k == "mission" else getattr(args, k))
                                       for k in PLAN_KEYS})
            result = run_sweep(af, chunks(vehicles, args.chunk), out, client, stream)
    except cluster_mod.ClusterError as e:
        print(f"tiltsitl sweep: error: {e}", file=stream)
        return EXIT_USAGE
    if len(result.rows) < len(vehicles):
        print(f"tiltsitl sweep: {len(vehicles) - len(result.rows)} of {len(vehicles)} vehicles are missing; "
              f"--resume {out} flies them", file=stream)
        return EXIT_FAILURE
    write_csv(out / CSV_NAME, result, variations)
    doc = summary(mission, [r.name for r in runs], variations, result, args.samples,
                  (0 if args.seed is None else args.seed) if args.samples else None, vehicle_steps(vehicles))
    if not args.no_plots:
        from tiltsitl.sweep import plots as sweep_plots  # matplotlib loads only when figures are drawn

        doc["figures"] = [p.name for p in sweep_plots.plot_all(result.rows, variations, doc["runs"], out)]
    (out / SUMMARY_NAME).write_text(json.dumps(jsonable(doc), indent=2) + "\n")
    rate = result.vehicle_steps / max(result.wall_s, 1e-9)
    timing = {"wall_s": result.wall_s, "vehicle_steps": result.vehicle_steps, "vehicle_steps_per_s": rate,
              "vehicles_per_chunk": args.chunk, "chunks": result.chunks_flown, "cluster": args.cluster,
              **(facts or {})}
    (out / TIMING_NAME).write_text(json.dumps(jsonable(timing), indent=2) + "\n")
    print(f"{len(vehicles)} vehicles, {doc['unstable']} unstable, {result.wall_s:.1f} s "
          f"({rate:,.0f} vehicle-steps/s); results in {out}/")
    return EXIT_FAILURE if result.failures else EXIT_OK


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "sweep", help="fly a mission with many vehicles whose parameters vary (grid or Monte-Carlo)",
        description="Fly a mission with many vehicles at once, varying registry parameters over a grid "
                    "(the cartesian product of every --vary) or by seeded uniform Monte-Carlo sampling "
                    "(--samples), here or on a dask cluster (--cluster). Writes results.csv, summary.json, "
                    "timing.json and figures; finished chunks go to DIR/parts as they arrive (--resume).")
    p.add_argument("mission", nargs="?", help="mission file (TOML) or a shipped mission's name, e.g. sweep_inertia")
    p.add_argument("--run", action="append", help="fly only this run of the mission (repeatable; default all)")
    p.add_argument("--vary", action="append", metavar="NAME=START:STOP:COUNT",
                   help="a registry parameter and its range in user units (repeatable); with --samples COUNT "
                        "may be left out and is ignored")
    p.add_argument("--samples", type=int, metavar="K", help="Monte-Carlo: K uniform random points instead of a grid")
    p.add_argument("--seed", type=int, metavar="S", help="seed of the Monte-Carlo sampling (default 0)")
    p.add_argument("--out", metavar="DIR", help="output folder")
    p.add_argument("--resume", metavar="DIR", help="finish the interrupted sweep in DIR (its chunks not yet written)")
    p.add_argument("--cluster", metavar="ADDRESS",
                   help="fly on dask.distributed: tcp://HOST:PORT (a running scheduler) or local:W (W worker "
                        "processes here); needs the cluster extra")
    p.add_argument("--chunk", type=int, metavar="N",
                   help="vehicles per chunk (default: here %d; on a cluster sized from the measured task overhead)"
                        % LOCAL_CHUNK)
    p.add_argument("--yes", action="store_true", help=f"fly more than {MAX_VEHICLES:,} vehicles")
    p.add_argument("--no-plots", action="store_true", help="skip the figures")
    p.add_argument("--max-log-mb", type=float, default=DEFAULT_MAX_LOG_MB, metavar="M",
                   help="memory for the slice logs of one chunk of vehicles (default: %(default)g)")
    p.set_defaults(func=_sweep)
