"""One mission flown by many vehicles whose parameters vary, as batches of the core, here or on a dask.distributed
cluster: the engine of ``tiltsitl sweep`` (its command line: ``sweep/cli.py``; what varies: ``sweep/variation.py``).

Every selected run of the mission is flown at every point of the variations, with
the varied values over the run's own parameters.

The vehicles of one run and one control rate share a setpoint table; they fly in chunks (one batch
of the core each: ``--chunk``, or LOCAL_CHUNK here, or sized from the cluster's measured task
overhead), each in slices of FLIGHT_SLICE_S whose 50 Hz log rows are folded into the in-flight
metrics (``inflight.py``: exactly ``tiltsitl.analysis.metrics.compute`` on the whole log) and
dropped. A vehicle whose state diverges (NaN, or |p| above ``DIVERGED_POS_M``) or that ends the run
lying on the ground while its reference is in the air (crashed) is marked unstable; a diverged one has
no metrics. Either is a result, not an error. Beside it, each row carries the linear prediction of
``control.stability`` (the largest spectral radius of the discrete loops).

``run_sweep`` writes ``DIR/parts/`` (a CSV part per chunk, as it finishes: see ``parts.py``; a resumed sweep
flies only the chunks missing there); ``write_csv`` and ``summary`` the results (one row per vehicle: run,
varied values, stability, metrics; the summary the same bytes wherever the chunks flew)."""

from __future__ import annotations

import itertools
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from tiltsitl import core, runner
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import ROW, column, lookup
from tiltsitl.control import stability, user
from tiltsitl.reference import mission as mission_mod
from tiltsitl.sweep import cluster as cluster_mod
from tiltsitl.sweep import inflight, parts
from tiltsitl.sweep.inflight import InFlight
from tiltsitl.sweep.variation import Variation

LOG_HZ = 50.0                 # sampling of the logs the metrics are computed from (the telemetry rate)
DIVERGED_POS_M = 1e3          # |p| beyond this (m), or any NaN, marks a vehicle unstable
CRASH_CLEARANCE_M = 0.05      # on the ground at the end while the reference is higher than this: crashed
OK, CRASHED, DIVERGED, FAILED = "ok", "crashed", "diverged", "failed"  # FAILED: could not be flown
FLIGHT_SLICE_S = 0.1          # simulated seconds per core call: the log held at once is 5 rows per vehicle
DEFAULT_MAX_LOG_MB = 256.0    # bound on the 50 Hz slice logs held at once (one chunk of vehicles)
LOCAL_CHUNK = 16384           # vehicles per chunk here: one batch for the numba threads, a part every ~20 s
PIPELINE_GROUPS = 2           # a batch this large flies as two fleets in turn: one's fold beside the other's flight
PIPELINE_MIN_VEHICLES = 256   # below, the fold is short against a thread's hand-over
MAX_VEHICLES = 100_000        # a sweep larger than this needs --yes
WARM_S = 0.05                 # simulated seconds of the small batch that times a cluster worker
TIMING_NAME = "timing.json"
CSV_NAME, SUMMARY_NAME = "results.csv", "summary.json"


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


class _Group:
    """Vehicles of a batch flown as one fleet, with their in-flight metrics and what marks them unstable."""

    def __init__(self, af, vehicles: list[Vehicle], schedule: inflight.Schedule):
        self.fleet = fleet_of(af, vehicles)
        self.acc = InFlight(vehicles[0].run.evaluation, schedule, self.fleet.n)
        self.bad = np.zeros(self.fleet.n, dtype=bool)
        self.last: np.ndarray | None = None

    def fold(self, log: np.ndarray) -> None:
        self.bad |= diverged_log(log)
        self.acc.fold(log)
        self.last = log[:, -1].copy()

    def outcomes(self) -> list[str]:
        div, cr = self.bad | diverged_state(self.fleet.x), crashed_last(self.last)
        return [DIVERGED if d else CRASHED if c else OK for d, c in zip(div, cr)]


class Folded:
    """The in-flight metrics of a batch flown in groups: vehicle k's (``metrics_of``), whichever group it was in."""

    def __init__(self, groups: list[_Group]):
        self._where = [(g.acc, k) for g in groups for k in range(g.fleet.n)]
        self.schedule = groups[0].acc.schedule

    def metrics_of(self, k: int) -> dict:
        acc, j = self._where[k]
        return acc.metrics_of(j)


def groups_of(n: int) -> int:
    """How many groups a batch of n vehicles flies in: PIPELINE_GROUPS from PIPELINE_MIN_VEHICLES on (the core
    of one group runs on the numba threads while the metrics of the other's last slice are folded in on
    another thread: the fold, numpy on one core, no longer leaves the second core idle), else one."""
    return PIPELINE_GROUPS if n >= PIPELINE_MIN_VEHICLES else 1


def fly(af, batch: list[Vehicle], progress=None, on_slice=None,
        groups: int | None = None) -> tuple[np.ndarray, list[str], Folded]:
    """Fly one batch (one run, one control rate) in slices of about FLIGHT_SLICE_S, folding each slice's
    log into the in-flight metrics and dropping it; returns (the parameter rows, outcomes, metrics).
    ``groups`` (default ``groups_of``): the batch flies as that many fleets in turn, each one's slice folded in
    while the next one's flies, so that at any time one slice log per vehicle is held, as with one group.
    Each vehicle's arithmetic is its own (its row, its noise index), so the results are the same to the bit.
    ``progress(vehicle_seconds)`` is called after every slice, ``on_slice(log)`` sees every slice (one group)."""
    run, rate = batch[0].run, batch[0].control_rate_hz
    sp = runner.reference_table(run, rate)
    durations = slices(int(round(run.duration_s * rate)), rate)
    times = inflight.call_times(durations, rate, LOG_HZ)
    schedule = inflight.Schedule.of(run.evaluation, np.concatenate(times), sp, 1.0 / rate)
    n_groups = groups_of(len(batch)) if groups is None or on_slice is not None else max(1, min(groups, len(batch)))
    bounds = np.linspace(0, len(batch), n_groups + 1).round().astype(int)
    flights = [_Group(af, batch[a:b], schedule) for a, b in zip(bounds[:-1], bounds[1:])]
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="sweep-fold") as folder:
        folding = None   # the fold of the slice flown last (another group's)
        for duration, t in zip(durations, times):
            for g in flights:
                log = g.fleet.advance(duration, sp, sp_t0=0.0, sp_dt=1.0 / rate, log_hz=LOG_HZ, keep_out=False)
                log = log[:, :len(t)]  # rows past a call's last sample stay NaN when the rate is not a multiple of LOG_HZ
                if folding is not None:
                    folding.result()   # (raises what the fold raised) its log is dropped before this one is folded
                if on_slice is not None:
                    on_slice(log)
                folding = folder.submit(g.fold, log)
                del log
            if progress is not None:
                progress(len(batch) * duration)
        if folding is not None:
            folding.result()
    outcomes = [o for g in flights for o in g.outcomes()]
    return np.concatenate([g.fleet.row for g in flights]), outcomes, Folded(flights)


def parameter_rows(af, batch: list[Vehicle]) -> np.ndarray:
    """(N, ROW) the core's parameter rows of vehicles of one run: core.parameter_row of the run's own
    parameters, with each varied column set for all at once (a row is every parameter times its scale,
    so the rows are those of parameter_row per vehicle; the values were checked by parse_variation)."""
    run = batch[0].run
    # the run's user controller (loaded on a worker too: its parameters registered before they are looked up)
    rows = np.tile(core.parameter_row(af, run.params, user.of_run(run)), (len(batch), 1))
    for name in dict.fromkeys(k for v in batch for k in v.varied):
        prm = lookup(name)
        which = [i for i, v in enumerate(batch) if name in v.varied]  # the others keep the run's value
        rows[which, column(prm)] = np.array([batch[i].varied[name] for i in which], dtype=float) * prm.scale
    rows[:, ROW.noise_index] = [v.index for v in batch]   # its sensor noise, whatever the chunk
    return rows


def fleet_of(af, batch: list[Vehicle]) -> core.Fleet:
    """The fleet of vehicles of one run, at the run's initial pose (what core.Fleet.create builds)."""
    run = batch[0].run
    x0, c0 = core.initial_state(run.initial.pos_ned_m, run.initial.quat)
    n = len(batch)
    return core.Fleet(af, np.tile(x0, (n, 1)), np.tile(c0, (n, 1)), parameter_rows(af, batch),
                      controller=user.of_run(run))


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
    rows, results, acc = fly(af, vehicles, progress)
    rho = stability.worst_spectral_radii(rows)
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
