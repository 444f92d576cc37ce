"""``python -m bench.side_by_side --old DIR --new DIR``: two checkouts' ``tiltsitl serve`` side by side.

Issue 20's three serve figures, each trial alternated between the two checkouts (old, new; then new, old;
...) so that the machine's load hits both alike: one vehicle asked ``--speed 174``, N = 100 on the ground at
x1 with the default telemetry (the README's 0.38 cores), and N = 1000 as 4 processes of 250 at x1
(``--batch-datagrams``, the fast streams at 10 Hz: the README's row).
The client is this checkout's bench (``sitl_figures.speed_trial``, ``swarm_figures.swarm_trial``); each
server runs the checkout its PYTHONPATH names. Speeds are read from the telemetry's own clock
(time_boot_ms against the wall clock), cores from /proc (CPU seconds per wall second). On a loaded machine
a server gets what the others leave it, so the figure that compares is the CPU cost: CPU seconds per
simulated second (cores / speed), whose inverse is the speed one free core would give.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

KINDS = ("x174", "n100", "n1000")
WINDOW_S = 5.0
TELEMETRY_HZ = 10.0


def cost(row: dict) -> float:
    """CPU seconds per simulated second of one trial (inf: the clock did not move)."""
    return row["cores"] / row["achieved"] if row["achieved"] > 0 else float("inf")


def summarise(rows: list[dict]) -> dict:
    """Per kind and tree: the trials' speeds, cores and costs, and the median cost."""
    out: dict = {}
    for r in rows:
        entry = out.setdefault(r["kind"], {}).setdefault(r["tree"], {"achieved": [], "cores": [], "cost": []})
        entry["achieved"].append(r["achieved"])
        entry["cores"].append(r["cores"])
        entry["cost"].append(cost(r))
    for trees in out.values():
        for entry in trees.values():
            entry["median_cost"] = statistics.median(entry["cost"])
    return out


def order(round_index: int) -> tuple[str, str]:
    """Which checkout goes first in a round: old first in even rounds, new first in odd ones."""
    return ("old", "new") if round_index % 2 == 0 else ("new", "old")


def trial(kind: str, tree: str, path: str) -> dict:
    from bench import sitl_figures, swarm_figures   # the clients load only when a trial runs

    os.environ["PYTHONPATH"] = path   # the servers (tiltsitl.launch.Sitl) inherit it
    wall0 = time.monotonic()
    if kind == "x174":
        achieved, rate, cores, _ = sitl_figures.speed_trial(174.0, WINDOW_S)
        row = {"achieved": achieved, "telemetry_hz": rate, "cores": cores}
    else:
        t = (swarm_figures.swarm_trial(100, 1.0, WINDOW_S) if kind == "n100" else
             swarm_figures.swarm_trial(250, 1.0, WINDOW_S, processes=4, telemetry_hz=TELEMETRY_HZ, every_stream=False,
                                       extra=(sitl_figures.BATCH_FLAG,)))
        row = {k: t[k] for k in ("achieved", "telemetry_hz", "cores", "lost", "vehicles_seen")}
    return {**row, "kind": kind, "tree": tree, "wall_s": time.monotonic() - wall0, "load": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.side_by_side", description=__doc__.split("\n\n")[0])
    p.add_argument("--old", required=True, metavar="DIR", help="the old checkout (its tiltsitl serves)")
    p.add_argument("--new", default=str(Path(__file__).resolve().parents[1]), metavar="DIR",
                   help="the new checkout (default: this one)")
    p.add_argument("--rounds", type=int, default=3, help="rounds of every kind, old and new each (default 3)")
    p.add_argument("--kinds", nargs="+", choices=KINDS, default=list(KINDS), help="the figures (default: all)")
    p.add_argument("--out", default="side_by_side.json", metavar="FILE", help="every trial and the summary")
    args = p.parse_args(argv)
    paths = {"old": args.old, "new": args.new}
    rows = []
    for rnd in range(args.rounds):
        for kind in args.kinds:
            for tree in order(rnd):
                rows.append(trial(kind, tree, paths[tree]))
                print(json.dumps(rows[-1]), flush=True)
    summary = summarise(rows)
    Path(args.out).write_text(json.dumps({"trials": rows, "summary": summary}, indent=1) + "\n")
    for kind, trees in summary.items():
        print(f"{kind}: " + "; ".join(f"{tree} CPU s per simulated s {e['median_cost']:.4f} (speeds "
                                      f"{', '.join(f'{a:.3g}' for a in e['achieved'])})" for tree, e in trees.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
