"""``make bench``: the simulator's speed figures against the targets, printed and written to bench.json.

    .venv/bin/python -m bench [--quick] [--out bench.json] [--skip SECTION ...]

Sections: core (single vehicle, batches, memory, compile/cache start-up), runner (headless
``tiltsitl simulate``), sitl (``tiltsitl serve``: highest sustained --speed, setpoints absorbed,
setpoint-to-control latency, setpoints lost, cores used), sweep (``tiltsitl sweep`` end to end against
the core, memory per vehicle in flight, 1 against 2 dask workers, 10^5 vehicles, estimates for 10^6 and
10^7), swarm (``serve --count N``, N = 1, 10, 100 (also for a minute), 254: speed factor, cores, telemetry rate, lost
frames). The core and runner figures are medians of several
repetitions, each measured in this one run; the serve figures are ladders, one trial (a fresh server)
per rung, the figure the highest rung passed. Every figure keeps the raw counts of its trials (steps
the core ran, wall seconds, the server's own summary) in bench.json. ``--quick`` shrinks every
workload (for the test suite; its numbers mean little).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from bench import core_figures, report
from tiltsitl.base.exitcodes import EXIT_OK  # noqa: E402

SECTIONS = ("core", "controllers", "runner", "sitl", "sweep", "swarm")
BUSY_LOAD = 0.5  # 1-minute load average above which the machine is not idle


def _core(quick: bool) -> list[report.Measurement]:
    if quick:
        return (core_figures.single_vehicle(sim_s=2.0, reps=3)
                + core_figures.batch([1, 64, 256], vehicle_steps=2e5, reps=3)
                + core_figures.batch([64], vehicle_steps=2e5, reps=3, undisturbed=True)
                + core_figures.memory_per_vehicle()
                + core_figures.allocation_cost(reps=1, calls=20_000)
                + core_figures.start_up(reps=1, cold=False))
    return (core_figures.single_vehicle(sim_s=100.0, reps=7)
            + core_figures.batch([1, 64, 1024, 16384], vehicle_steps=1.6e7, reps=5)
            + core_figures.batch([16384], vehicle_steps=1.6e7, reps=5, undisturbed=True)
            + core_figures.memory_per_vehicle()
            + core_figures.allocation_cost(reps=5, calls=1_000_000)
            + core_figures.start_up(reps=3, cold=True))


def _controllers(quick: bool) -> list[report.Measurement]:
    from bench import controller_figures  # the user controllers compile only when this section runs

    return controller_figures.all_figures(quick=quick)


def _runner(quick: bool) -> list[report.Measurement]:
    from bench import runner_figures  # the runner's modules load only when its section runs

    return runner_figures.headless(reps=1 if quick else 5, quick=quick)


def _sitl(quick: bool) -> list[report.Measurement]:
    from bench import sitl_figures  # the SITL client's modules load only when its section runs

    return sitl_figures.all_figures(quick=quick)


def _sweep(quick: bool) -> list[report.Measurement]:
    from bench import sweep_figures  # dask and the sweep's modules load only when its section runs

    return sweep_figures.all_figures(quick=quick)


def _swarm(quick: bool) -> list[report.Measurement]:
    from bench import swarm_figures  # the swarm's modules load only when its section runs

    return swarm_figures.all_figures(quick=quick)


MEASURE = {"core": _core, "controllers": _controllers, "runner": _runner, "sitl": _sitl, "sweep": _sweep,
           "swarm": _swarm}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small workloads, one or few repetitions")
    ap.add_argument("--out", default="bench.json", help="JSON file to write (default: %(default)s)")
    ap.add_argument("--skip", action="append", choices=SECTIONS, default=[], help="leave a section out")
    args = ap.parse_args(argv)
    measurements: list[report.Measurement] = []
    loads = {"start": report.load_average()}
    if loads["start"] > BUSY_LOAD:
        print(f"bench: warning: load average {loads['start']:.2f} before starting: other work shares the cores "
              f"and lowers every figure", file=sys.stderr)
    for section in SECTIONS:
        if section in args.skip:
            continue
        t0 = time.perf_counter()
        print(f"bench: {section} ...", file=sys.stderr, flush=True)
        measurements += MEASURE[section](args.quick)
        loads[section] = report.load_average()
        print(f"bench: {section} done in {time.perf_counter() - t0:.1f} s (load average {loads[section]:.2f})",
              file=sys.stderr, flush=True)
    print(report.table(measurements))
    report.write_json(Path(args.out), measurements, args.quick, loads)
    print(f"wrote {args.out}")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
