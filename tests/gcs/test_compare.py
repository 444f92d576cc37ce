"""The controller comparison of the demo report (gcs/compare.py): its built-in rows are what ``tiltsitl
simulate`` measures, a user controller's row is that controller's flight."""

from __future__ import annotations

from pathlib import Path

import pytest

from gcs import compare
from tiltsitl import runner
from tiltsitl.control import user
from tiltsitl.reference import mission

TEMPLATE = Path(__file__).resolve().parents[2] / "examples" / "controllers" / "template.py"


@pytest.fixture(scope="module")
def case_c():
    return compare.compare(["case_c"], [str(TEMPLATE)])


def test_the_built_in_rows_are_the_simulated_runs_metrics(case_c, tmp_path):
    head, eso, pid, mine = case_c["case_c/eso"]
    assert head[0] == "controller" and [eso[0], pid[0], mine[0]] == ["ESO-PD", "PID", "template PD"]
    results = {r.name: r.metrics for r in runner.execute(mission.load(mission.resolve("case_c")), tmp_path,
                                                          plots=False, progress=None)}
    for row, run in ((eso, "eso"), (pid, "pid")):
        assert row[1:] == [f"{results[run][key]:.4g}" for key, _ in compare.COLUMNS]


def test_a_user_controllers_row_is_its_own_flight(case_c):
    m = mission.load(mission.resolve("case_c"), controllers=user.load)
    run = m.flown_by(user.load(TEMPLATE).spec).runs[0]
    rows, _, _ = runner.simulate_run(run, m.airframe)
    expected = compare.metrics.compute(compare.FlightData.from_out_rows(rows), run.evaluation)
    assert case_c["case_c/eso"][3][1:] == [f"{expected[key]:.4g}" for key, _ in compare.COLUMNS]
    assert "<h3>case_c/eso</h3>" in compare.html(case_c) and "| template PD |" in compare.markdown(case_c)
