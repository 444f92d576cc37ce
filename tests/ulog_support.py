"""Helpers for the ULog tests: one short headless flight written both ways (.tlog and .ulg)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from tiltsitl import runner
from tiltsitl.reference import mission as mission_mod
from tiltsitl.telemetry import tlog, ulog

MISSION = Path(__file__).resolve().parents[1] / "mission" / "case_c.toml"
STEPS = 1000   # control steps: 2 s at the paper's 500 Hz


def headless_pair(folder: Path, params: dict | None = None):
    """(rows, airframe, flight.tlog, flight.ulg) of the first STEPS steps of case C's first run."""
    m = mission_mod.load(MISSION)
    run = m.runs[0]
    if params:
        run = dataclasses.replace(run, params={**run.params, **params})
    rows, _, _ = runner.simulate_run(run, m.airframe, steps=STEPS)
    t, u = folder / "flight.tlog", folder / "flight.ulg"
    tlog.write_headless(t, rows, motor_max_rad_s=m.airframe.motor_max_rad_s)
    ulog.write_headless(u, rows, m.airframe, run.params)
    return rows, m.airframe, t, u
