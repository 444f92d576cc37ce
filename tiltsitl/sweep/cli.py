"""``tiltsitl sweep``: the command line of a sweep (the engine is ``sweep/batch.py``).

    tiltsitl sweep MISSION.toml [--run NAME ...] --vary NAME=START:STOP:COUNT [--vary ...]
                   [--samples K [--seed S]] --out DIR [--cluster tcp://HOST:PORT | local:W] [--chunk N]
                   [--yes] [--no-plots] [--max-log-mb M]
    tiltsitl sweep --resume DIR [--cluster ...] [--no-plots]

Each ``--vary`` names a parameter of the registry (``params.py``: the simulated world ``SIM_*`` and
the controller, e.g. ESO_M_B1, CTL_RATE_HZ), in the registry's user units. Without ``--samples`` the
vehicles are the cartesian product of the ranges (``numpy.linspace(START, STOP, COUNT)`` each);
with ``--samples K`` they are K points drawn uniformly from the ranges (whole numbers for integer
parameters), point i from counter block i of a Philox generator seeded with ``--seed``, and COUNT may
be left out (``sweep/variation.py``). Every selected run of the mission file (all of them by default) is flown
at every point, with the varied values over the run's own parameters. More than MAX_VEHICLES vehicles need
``--yes``.

Writes ``DIR/sweep.json`` (the plan), ``DIR/parts/`` (a CSV part per chunk, as it finishes: see
``parts.py``; ``--resume DIR`` flies only the chunks missing there), then ``DIR/results.csv`` (one
row per vehicle: run, varied values, stability, metrics), ``DIR/summary.json`` (the same bytes
wherever the chunks flew), ``DIR/timing.json`` and, unless ``--no-plots``, figures (``plots.py``).
Unknown parameter names, bad ranges and a cluster that cannot take the sweep are errors that name
what is wrong (exit code 2); vehicles that could not be flown are named and make the exit code 1.
"""

from __future__ import annotations

import contextlib
import json
import statistics
import sys
from pathlib import Path

from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.base.jsonsafe import jsonable
from tiltsitl.base.params import ParamError
from tiltsitl.base.tomlfile import FileError
from tiltsitl.control import user
from tiltsitl.reference import mission as mission_mod
from tiltsitl.sweep import cluster as cluster_mod
from tiltsitl.sweep import parts
from tiltsitl.sweep.batch import (CSV_NAME, DEFAULT_MAX_LOG_MB, LOCAL_CHUNK, MAX_VEHICLES, SUMMARY_NAME, TIMING_NAME,
                                  Vehicle, chunks, memory_chunk, plan, run_sweep, summary, vehicle_steps, warm_worker,
                                  write_csv)
from tiltsitl.sweep.variation import SweepError, Variation, check_distinct, grid, monte_carlo, parse_variation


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
        # the controllers (--controller, the mission's own) loaded before --vary names their parameters
        controller = user.for_many(args, "a sweep")
        mission = mission_mod.load(mission_mod.resolve(args.mission), controllers=user.load).flown_by(controller)
        variations, points = _points(args)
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
        "sweep", help="fly a mission file with many vehicles whose parameters vary (grid or Monte-Carlo)",
        description="Fly a mission file with many vehicles at once, varying registry parameters over a grid "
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
    user.add_argument(p)
    p.add_argument("--max-log-mb", type=float, default=DEFAULT_MAX_LOG_MB, metavar="M",
                   help="memory for the slice logs of one chunk of vehicles (default: %(default)g)")
    p.set_defaults(func=_sweep)
