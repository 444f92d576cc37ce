"""The controllers side by side: the paper's cases flown headless by the built-in ESO-PD and PID and by user
controllers (docs/controllers.md), one table per case, as text or HTML for the demo report.

Each cell is one headless run (``tiltsitl.runner.simulate_run``: the kernel, disturbances and evaluation
window of ``tiltsitl simulate``), judged by the metrics the ground station computes.
"""

from __future__ import annotations

import dataclasses

from tiltsitl import runner
from tiltsitl.analysis import metrics
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base.params import CTL_ESO_PD, CTL_PID
from tiltsitl.control import user
from tiltsitl.reference import mission as mission_mod

# the scenarios of each case: its runs that differ in the vehicle or the reference, not in the controller
SCENARIOS = {"case_a": ["paper"], "case_b": ["paper"], "case_c": ["eso"], "case_d": ["j050", "j100", "j150"]}
COLUMNS = (("position_rms_m", "pos rms m"), ("position_max_m", "pos max m"),
           ("attitude_rms_deg", "att rms deg"), ("attitude_max_deg", "att max deg"))
BUILT_IN = {"ESO-PD": {"CTL_TYPE": CTL_ESO_PD}, "PID": {"CTL_TYPE": CTL_PID}}


def fly(run, af, spec: str | None, params: dict) -> dict:
    """The metrics of ``run`` flown by the user controller ``spec`` (None: the built-in one ``params`` pick)."""
    run = dataclasses.replace(run, controller=spec, params={**run.params, **params})
    rows, _, fleet = runner.simulate_run(run, af)
    m = metrics.compute(FlightData.from_out_rows(rows), run.evaluation)
    m["fault"] = bool(fleet.faulted()[0])
    return m


def compare(cases: list[str], specs: list[str]) -> dict[str, list[list[str]]]:
    """scenario ("case_c/eso") -> rows (titles first): the built-in controllers and each of ``specs``."""
    flown = {name: (None, params) for name, params in BUILT_IN.items()}
    for spec in specs:
        c = user.load(spec)
        flown[c.name] = (c.spec, {})
    out = {}
    for case in cases:
        m = mission_mod.load(mission_mod.resolve(case), controllers=user.load)
        for run in m.select(SCENARIOS.get(case)):
            rows = [["controller", *(title for _, title in COLUMNS)]]
            for name, (spec, params) in flown.items():
                r = fly(run, m.airframe, spec, params)
                rows.append([name + (" (NaN: motors stopped)" if r["fault"] else ""),
                             *(f"{r[key]:.4g}" for key, _ in COLUMNS)])
            out[f"{case}/{run.name}"] = rows
    return out


def markdown(tables: dict[str, list[list[str]]]) -> str:
    lines = []
    for scenario, (head, *body) in tables.items():
        lines += [scenario, "", "| " + " | ".join(head) + " |", "|---|" + "---:|" * (len(head) - 1)]
        lines += ["| " + " | ".join(r) + " |" for r in body] + [""]
    return "\n".join(lines)


def html(tables: dict[str, list[list[str]]]) -> str:
    parts = []
    for scenario, (head, *body) in tables.items():
        rows = ["<tr>" + "".join(f"<th>{c}</th>" for c in head) + "</tr>"]
        rows += ["<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in body]
        parts.append(f"<h3>{scenario}</h3>\n<table>\n" + "\n".join(rows) + "\n</table>")
    return "\n".join(parts)
