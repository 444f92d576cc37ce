"""Fly the paper's cases with four controllers and print a table per case: the paper's ESO-PD and its PID
baseline (built in), and the two example laws of this folder (geometric SE(3), LQR with integral action).

    python examples/controllers/compare.py [case_a case_c ...]

Each row is one headless run (tiltsitl.runner.simulate_run: the same kernel, disturbances and evaluation
window as ``tiltsitl simulate``), judged by the metrics the ground station computes.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from tiltsitl import runner
from tiltsitl.analysis import metrics
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base.params import CTL_ESO_PD, CTL_PID
from tiltsitl.control import user
from tiltsitl.reference import mission

HERE = Path(__file__).resolve().parent
# the scenario of each case: its runs that differ in the vehicle or the reference, not in the controller
SCENARIOS = {"case_a": ["paper"], "case_b": ["paper"], "case_c": ["eso"], "case_d": ["j050", "j100", "j150"]}
COLUMNS = (("position_rms_m", "pos rms m", 1.0), ("position_max_m", "pos max m", 1.0),
           ("attitude_rms_deg", "att rms deg", 1.0), ("attitude_max_deg", "att max deg", 1.0))


def controllers() -> dict[str, tuple[str | None, dict]]:
    """name -> (user controller spec or None, parameters over the run's)."""
    return {"ESO-PD": (None, {"CTL_TYPE": CTL_ESO_PD}), "PID": (None, {"CTL_TYPE": CTL_PID}),
            "SE(3)": (user.load(HERE / "se3.py").spec, {}), "LQR": (user.load(HERE / "lqr.py").spec, {})}


def fly(run, af, spec: str | None, params: dict) -> dict:
    run = dataclasses.replace(run, controller=spec, params={**run.params, **params})
    rows, _, fleet = runner.simulate_run(run, af)
    m = metrics.compute(FlightData.from_out_rows(rows), run.evaluation)
    m["fault"] = bool(fleet.faulted()[0]) if spec else False
    return m


def table(case: str) -> str:
    m = mission.load(mission.resolve(case), controllers=user.load)
    lines = []
    for run in m.select(SCENARIOS.get(case)):
        lines += [f"{case}/{run.name}", "", "| controller | " + " | ".join(c[1] for c in COLUMNS) + " |",
                  "|---|" + "---:|" * len(COLUMNS)]
        for name, (spec, params) in controllers().items():
            r = fly(run, m.airframe, spec, params)
            cells = [f"{r[key] * k:.4g}" for key, _, k in COLUMNS]
            lines.append(f"| {name}{' (NaN: stopped)' if r['fault'] else ''} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    for case in sys.argv[1:] or list(SCENARIOS):
        print(table(case))
