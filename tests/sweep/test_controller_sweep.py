"""A sweep of a user controller (--controller, docs/controllers.md) over one of its own parameters: each
vehicle flies what a single run with that value flies."""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

from tiltsitl import cli, runner
from tiltsitl.analysis import flightlog, metrics
from tiltsitl.control import user
from tiltsitl.reference import mission

TEMPLATE = Path(__file__).resolve().parents[2] / "examples" / "controllers" / "template.py"
MISSION = """name = "step_up"
duration_s = 3.0
controller = "{law}"
[params]
SIM_DIST_TYPE = 2
SIM_DIST_FX = 3.0
[trajectory]
kind = "step"
position_ned_m = [0, 0, -1]
"""


def test_a_sweep_over_a_controller_parameter_flies_each_value_as_a_single_run(tmp_path):
    path = tmp_path / "step_up.toml"
    path.write_text(MISSION.format(law=TEMPLATE))
    assert cli.main(["sweep", str(path), "--vary", "TPL_KP=4:16:3", "--out", str(tmp_path / "s"), "--no-plots"]) == 0
    rows = list(csv.DictReader((tmp_path / "s" / "results.csv").open()))
    assert [float(r["TPL_KP"]) for r in rows] == [4.0, 10.0, 16.0] and all(r["outcome"] == "ok" for r in rows)
    # a constant 3 N push: the PD's offset is F / (m k_p), so a stiffer one ends nearer the reference
    final = [float(r["final_position_error_m"]) for r in rows]
    assert final[0] > final[1] > final[2]
    m = mission.load(path, controllers=user.load)
    run = dataclasses.replace(m.runs[0], params={**m.runs[0].params, "TPL_KP": 10.0})
    log, _, _ = runner.simulate_run(run, m.airframe)
    single = metrics.compute(flightlog.FlightData.from_out_rows(log), run.evaluation)
    assert float(rows[1]["position_max_m"]) == single["position_max_m"]
