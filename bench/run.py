"""``make bench``: the simulator's speed figures against the targets, printed and written to bench.json.

    .venv/bin/python bench/run.py [--quick] [--out bench.json] [--skip SECTION ...]

Sections: core (single vehicle, batches, memory, compile/cache start-up), runner (headless
``tiltsitl simulate``), sitl (``tiltsitl serve``: highest sustained --speed, setpoints absorbed,
setpoint-to-control latency, cores used), swarm (``serve --count N``, N = 1, 10, 100, 254: speed factor,
cores, telemetry rate, lost frames). Every figure is the median of several repetitions, each measured
in this one run. ``--quick`` shrinks every workload (for the test suite; its numbers mean little).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))  # the repository's tiltsitl, run from anywhere

import core_figures  # noqa: E402
import report  # noqa: E402

SECTIONS = ("core", "runner", "sitl", "swarm")
BUSY_LOAD = 0.5  # 1-minute load average above which the machine is not idle


def _core(quick: bool) -> list[report.Measurement]:
    if quick:
        return (core_figures.single_vehicle(sim_s=2.0, reps=3)
                + core_figures.batch([1, 64, 256], vehicle_steps=2e5, reps=3)
                + core_figures.batch([64], vehicle_steps=2e5, reps=3, undisturbed=True)
                + core_figures.memory_per_vehicle()
                + core_figures.start_up(reps=1, cold=False))
    return (core_figures.single_vehicle(sim_s=100.0, reps=7)
            + core_figures.batch([1, 64, 1024, 16384], vehicle_steps=1.6e7, reps=5)
            + core_figures.batch([16384], vehicle_steps=1.6e7, reps=5, undisturbed=True)
            + core_figures.memory_per_vehicle()
            + core_figures.start_up(reps=3, cold=True))


def _runner(quick: bool) -> list[report.Measurement]:
    import runner_figures

    return runner_figures.headless(reps=1 if quick else 5, quick=quick)


def _sitl(quick: bool) -> list[report.Measurement]:
    import sitl_figures

    return sitl_figures.all_figures(quick=quick)


def _swarm(quick: bool) -> list[report.Measurement]:
    import swarm_figures

    return swarm_figures.all_figures(quick=quick)


MEASURE = {"core": _core, "runner": _runner, "sitl": _sitl, "swarm": _swarm}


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
    return 0


if __name__ == "__main__":
    sys.exit(main())
