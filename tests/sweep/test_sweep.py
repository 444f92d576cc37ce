"""``tiltsitl sweep``: what varies, what it writes, and that its numbers are those of single runs."""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from tiltsitl import cli, runner
from tiltsitl.analysis import flightlog, metrics
from tiltsitl.base import airframe
from tiltsitl.base.params import ROW
from tiltsitl.control import stability
from tiltsitl.core import Fleet
from tiltsitl.reference import mission
from tiltsitl.sweep import batch as sweep
from tiltsitl.sweep import variation

# A short roll-and-climb step from hover: long enough for the metrics to mean something, short enough
# for a test: case d's roll step with a climb of 0.5 m, 3 s.
MISSION = """\
name = "mini"
duration_s = 3.0
[initial]
position_ned_m = [0.0, 0.0, -3.0]
[trajectory]
kind = "step"
position_ned_m = [0.0, 0.0, -3.5]
attitude_deg = [10.0, 0.0, 0.0]
step_time_s = 0.2
[evaluation]
window_s = [0.2, 3.0]
settle_on = "attitude"
[[run]]
name = "eso"
[[run]]
name = "pid"
params = { CTL_TYPE = 1, SIM_DIST_TYPE = 1, SIM_DIST_SCALE = 0.1 }
"""


@pytest.fixture
def mission_file(tmp_path: Path) -> Path:
    path = tmp_path / "mini.toml"
    path.write_text(MISSION)
    return path


def read_csv(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def number(cell: str) -> float:
    return math.nan if cell == "" else float(cell)


def single_run_metrics(mission_path: Path, run_name: str, varied: dict[str, float]) -> dict:
    """The runner's own single-vehicle simulation of that run with those values, judged by tiltsitl.analysis.metrics."""
    m = mission.load(mission_path)
    run = next(r for r in m.runs if r.name == run_name)
    run = dataclasses.replace(run, params={**run.params, **varied})
    rows, _, _ = runner.simulate_run(run, airframe.load())
    return metrics.compute(flightlog.FlightData.from_out_rows(rows), run.evaluation)


# --- the command line, end to end --------------------------------------------------------------

def test_a_grid_sweep_writes_the_table_summary_and_figures_and_equals_single_runs(mission_file, tmp_path, capsys):
    out = tmp_path / "out"
    code = cli.main(["sweep", str(mission_file), "--vary", "SIM_J_SCALE=0.5:1.5:3", "--vary", "CTL_RATE_HZ=500:1000:2",
                     "--out", str(out)])
    assert code == 0
    err = capsys.readouterr().err
    assert "sweep [" in err and "vehicles" in err  # the progress bar
    assert "failed as one batch" not in err  # every chunk flew as one batch of the core
    rows = read_csv(out / "results.csv")
    assert len(rows) == 2 * 3 * 2  # runs x grid
    assert [(r["run"], float(r["SIM_J_SCALE"]), float(r["CTL_RATE_HZ"])) for r in rows[:3]] == [
        ("eso", 0.5, 500.0), ("eso", 0.5, 1000.0), ("eso", 1.0, 500.0)]
    assert all(r["outcome"] == "ok" and r["stable"] == "1" for r in rows)
    for r in rows:
        varied = {"SIM_J_SCALE": float(r["SIM_J_SCALE"]), "CTL_RATE_HZ": float(r["CTL_RATE_HZ"])}
        want = single_run_metrics(mission_file, r["run"], varied)
        for key in ("position_rms_m", "attitude_rms_deg", "final_position_error_m", "settling_time_s",
                    "motor_speed_max_rad_s", "saturated_fraction"):
            expected = math.nan if want[key] is None else want[key]  # None: does not exist (never settled)
            assert number(r[key]) == pytest.approx(expected, rel=1e-9, abs=1e-12, nan_ok=True), (r["run"], varied, key)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["vehicles"] == 12 and summary["unstable"] == 0 and summary["mode"] == "grid"
    assert [v["name"] for v in summary["variations"]] == ["SIM_J_SCALE", "CTL_RATE_HZ"]
    for name in summary["figures"]:
        assert (out / name).stat().st_size > 1000
    assert set(summary["figures"]) == {"metrics_vs_SIM_J_SCALE.png", "metrics_vs_CTL_RATE_HZ.png",
                                       "stability_SIM_J_SCALE_CTL_RATE_HZ.png"}


def test_chunking_does_not_change_the_numbers(mission_file, tmp_path):
    """One vehicle per chunk (a tiny log budget) gives the table of one batch."""
    args = ["sweep", str(mission_file), "--run", "eso", "--vary", "SIM_MASS_SCALE=0.8:1.2:3", "--no-plots"]
    assert cli.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "b"), "--chunk", "1", "--max-log-mb", "0.01"]) == 0
    assert read_csv(tmp_path / "a" / "results.csv") == read_csv(tmp_path / "b" / "results.csv")
    assert not list((tmp_path / "a").glob("*.png"))


def test_a_batch_flown_in_two_groups_is_the_batch_flown_as_one_to_the_bit(mission_file):
    """The pipelined flight (two fleets in turn, each one's slice folded in while the other flies) against one
    fleet: every vehicle's outcome and metrics equal, bit for bit; noisy sensors keyed by the vehicle's number."""
    (run,) = mission.load(mission_file).select(["eso"])
    run = dataclasses.replace(run, params={**run.params, "SIM_SENS_PRESET": 2})
    vehicles = sweep.plan([run], variation.grid([variation.parse_variation("SIM_J_SCALE=0.5:2:7")]))
    af = airframe.load()
    rows_1, outcomes_1, one = sweep.fly(af, vehicles, groups=1)
    rows_2, outcomes_2, two = sweep.fly(af, vehicles, groups=2)
    assert np.array_equal(rows_1, rows_2, equal_nan=True) and outcomes_1 == outcomes_2
    for k in range(len(vehicles)):
        assert json.dumps(one.metrics_of(k)) == json.dumps(two.metrics_of(k)), k   # NaN, None and floats alike
    assert len({one.metrics_of(k)["attitude_rms_deg"] for k in range(len(vehicles))}) == len(vehicles)
    assert sweep.groups_of(sweep.PIPELINE_MIN_VEHICLES) == 2 and sweep.groups_of(sweep.PIPELINE_MIN_VEHICLES - 1) == 1


def test_chunking_does_not_change_the_sensor_noise(tmp_path):
    """With noisy sensors (the GNSS preset) each vehicle's draws are keyed by its number in the sweep, not
    by its place in a chunk: three vehicles alike but for their number fly three different noises, and one
    vehicle per chunk gives the table of one batch."""
    noisy = tmp_path / "noisy.toml"
    noisy.write_text(MISSION.replace('name = "eso"\n', 'name = "eso"\nparams = { SIM_SENS_PRESET = 2 }\n', 1))
    args = ["sweep", str(noisy), "--run", "eso", "--vary", "SIM_MASS_SCALE=1.0:1.0:3", "--no-plots"]
    assert cli.main(args + ["--out", str(tmp_path / "a")]) == 0
    assert cli.main(args + ["--out", str(tmp_path / "b"), "--chunk", "1", "--max-log-mb", "0.01"]) == 0
    table = read_csv(tmp_path / "a" / "results.csv")
    assert table == read_csv(tmp_path / "b" / "results.csv")
    errors = {row["position_rms_m"] for row in table}
    assert len(table) == 3 and len(errors) == 3, table


def test_diverging_and_crashing_vehicles_are_results_not_errors(mission_file, tmp_path):
    """At 100 Hz the moment observer with beta1 = 600 is unstable (forward Euler, 1 - beta1 dt = -5):
    the state blows up. With beta1 = 50 at 100 Hz the loop is unstable too, slower: the vehicle falls."""
    path = tmp_path / "long.toml"
    path.write_text(mission_file.read_text().replace("duration_s = 3.0", "duration_s = 6.0")
                    .replace("window_s = [0.2, 3.0]", "window_s = [0.2, 6.0]"))
    out = tmp_path / "out"
    code = cli.main(["sweep", str(path), "--run", "eso", "--vary", "ESO_M_B1=50:600:2",
                     "--vary", "CTL_RATE_HZ=100:1000:2", "--out", str(out)])
    assert code == 0
    rows = {(float(r["ESO_M_B1"]), float(r["CTL_RATE_HZ"])): r for r in read_csv(out / "results.csv")}
    assert rows[(600.0, 100.0)]["outcome"] == "diverged"
    assert rows[(600.0, 100.0)]["position_rms_m"] == ""  # no metrics of a diverged flight
    assert rows[(50.0, 100.0)]["outcome"] == "crashed"
    assert rows[(50.0, 100.0)]["stable"] == "0"
    assert rows[(50.0, 1000.0)]["outcome"] == rows[(600.0, 1000.0)]["outcome"] == "ok"
    # the linear prediction agrees where it is clear-cut
    for r in rows.values():
        rho = float(r["predicted_spectral_radius"])
        assert (rho < 1.0) == (r["stable"] == "1"), r
    summary = json.loads((out / "summary.json").read_text())
    assert summary["unstable"] == 2
    assert "stability_ESO_M_B1_CTL_RATE_HZ.png" in summary["figures"]


def test_monte_carlo_is_seeded_and_stays_in_range(mission_file, tmp_path):
    def table(seed: int, name: str) -> list[dict]:
        out = tmp_path / name
        assert cli.main(["sweep", str(mission_file), "--run", "eso", "--vary", "SIM_J_SCALE=0.5:2",
                         "--vary", "SIM_MOT_FAIL=0:0:1", "--samples", "4", "--seed", str(seed),
                         "--out", str(out), "--no-plots"]) == 0
        return read_csv(out / "results.csv")

    a, b, c = table(7, "a"), table(7, "b"), table(8, "c")
    assert a == b
    assert [r["SIM_J_SCALE"] for r in a] != [r["SIM_J_SCALE"] for r in c]
    assert all(0.5 <= float(r["SIM_J_SCALE"]) <= 2.0 for r in a + c)
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["mode"] == "monte-carlo"


# --- bad requests: exit code 2 and a message that names the parameter --------------------------

@pytest.mark.parametrize("vary, fragments", [
    (["SIM_J_SCLAE=0.5:2:3"], ["SIM_J_SCLAE", "SIM_J_SCALE"]),
    (["SIM_J_SCALE=0.01:2:3"], ["SIM_J_SCALE", "out of range"]),
    (["SIM_J_SCALE=0.5:2"], ["SIM_J_SCALE", "START:STOP:COUNT"]),
    (["SIM_J_SCALE=0.5:2:x"], ["SIM_J_SCALE", "COUNT"]),
    (["SIM_J_SCALE=0.5:2:0"], ["SIM_J_SCALE", "at least 1"]),
    (["SIM_J_SCALE=a:2:3"], ["SIM_J_SCALE", "numbers"]),
    (["CTL_TYPE=0:1:3"], ["CTL_TYPE", "whole numbers"]),
    (["COM_OF_LOSS_T=1:2:2"], ["COM_OF_LOSS_T", "not a parameter of the simulation core"]),
    (["SIM_J_SCALE=1:2:2", "sim_j_scale=1:2:2"], ["SIM_J_SCALE", "twice"]),
    (["SIM_J_SCALE"], ["NAME=START:STOP:COUNT"]),
])
def test_bad_variations_fail_naming_the_parameter(mission_file, tmp_path, capsys, vary, fragments):
    args = ["sweep", str(mission_file), "--out", str(tmp_path / "out")]
    for v in vary:
        args += ["--vary", v]
    assert cli.main(args) == 2
    err = capsys.readouterr().err
    for fragment in fragments:
        assert fragment in err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extra, fragment", [
    (["--run", "nope"], "no run named nope"),
    (["--seed", "3"], "--seed only applies with --samples"),
    (["--samples", "0"], "--samples must be at least 1"),
    (["--max-log-mb", "0"], "--max-log-mb"),
])
def test_bad_options_fail_clearly(mission_file, tmp_path, capsys, extra, fragment):
    args = ["sweep", str(mission_file), "--vary", "SIM_J_SCALE=1:2:2", "--out", str(tmp_path / "out")] + extra
    assert cli.main(args) == 2
    assert fragment in capsys.readouterr().err


def test_nothing_to_vary_and_a_missing_mission_fail_clearly(tmp_path, capsys):
    assert cli.main(["sweep", str(tmp_path / "none.toml"), "--vary", "SIM_J_SCALE=1:2:2", "--out", str(tmp_path)]) == 2
    assert "none.toml" in capsys.readouterr().err
    (tmp_path / "m.toml").write_text(MISSION)
    assert cli.main(["sweep", str(tmp_path / "m.toml"), "--out", str(tmp_path)]) == 2
    assert "--vary" in capsys.readouterr().err


# --- the pieces --------------------------------------------------------------------------------

@pytest.mark.parametrize("rate_hz", [1000.0, 500.0, 333.0, 20000.0])
def test_progress_slices_cover_the_run_in_whole_log_periods(rate_hz):
    n_steps = int(round(3.3 * rate_hz))
    pieces = [round(d * rate_hz) for d in sweep.slices(n_steps, rate_hz)]
    log_every = round(rate_hz / sweep.LOG_HZ)
    assert sum(pieces) == n_steps
    assert all(p % log_every == 0 for p in pieces[:-1])
    assert all(abs(d * rate_hz - round(d * rate_hz)) < 1e-9 for d in sweep.slices(n_steps, rate_hz))


def test_a_batchs_parameter_rows_are_those_the_core_builds_vehicle_by_vehicle(mission_file):
    """Columns set at once for the batch, against core.Fleet.create (parameter_row per vehicle), with a
    parameter in degrees (scaled to radians), the motor lag (whose default the airframe sets) and the
    run's own parameters (the PID run's disturbance)."""
    pid = next(r for r in mission.load(mission_file).runs if r.name == "pid")
    points = variation.grid([variation.parse_variation(s) for s in ("SIM_GUST_DIR=-90:45:3", "SIM_MOT_TC=0:0.02:2",
                                                                    "CTL_RATE_HZ=500:1000:2")])
    vehicles = sweep.plan([pid], points)
    af = airframe.load()
    want = Fleet.create(af, [v.params for v in vehicles], pos_ned_m=pid.initial.pos_ned_m, quat=pid.initial.quat)
    got = sweep.fleet_of(af, vehicles)
    # equal_nan: an actuator no failure holds is NaN in the row (params.NO_HOLD)
    assert np.array_equal(got.row, want.row, equal_nan=True) and np.array_equal(got.x, want.x)
    assert np.array_equal(got.c, want.c)
    assert got.row[1, ROW.SIM_GUST_DIR] == pytest.approx(math.radians(-90.0))


def test_the_batch_spectral_radii_are_the_stability_modules_loop_by_loop():
    """stability.worst_spectral_radii over a mixed batch (ESO and PID, rates, inertia and mass, an observer
    gain) against spectral_radius of each of axis_loops' loops, to the bit."""
    rng = np.random.default_rng(3)
    params = [{"CTL_TYPE": int(i % 3 == 0), "SIM_J_SCALE": float(rng.uniform(0.3, 3.0)),
               "SIM_MASS_SCALE": float(rng.uniform(0.5, 2.0)), "CTL_RATE_HZ": float(rng.choice([100, 150, 333, 1000])),
               "ESO_M_B1": float(rng.uniform(50.0, 600.0))} for i in range(60)]
    rows = Fleet.create(airframe.load(), params).row
    want = [max(stability.spectral_radius(a, float(r[ROW.CTL_RATE_HZ])) for a in stability.axis_loops(r).values())
            for r in rows]
    got = stability.worst_spectral_radii(rows)
    assert got.tolist() == want
    assert 0 < sum(w >= 1.0 for w in want) < len(want)  # both sides of the boundary


def test_the_prediction_is_the_stability_modules_worst_loop():
    """docs/control.md: with the true inertia at half the nominal, the observers need over 200 Hz."""
    for rate_hz, unstable in ((150.0, True), (1000.0, False)):
        fleet = Fleet.create(airframe.load(), {"CTL_RATE_HZ": rate_hz, "SIM_J_SCALE": 0.5})
        rho = sweep.predicted_spectral_radius(fleet.row[0])
        assert rho == max(stability.spectral_radius(a, rate_hz) for a in stability.axis_loops(fleet.row[0]).values())
        assert (rho >= 1.0) == unstable


def test_divergence_is_nan_or_far_and_a_crash_is_ground_under_an_airborne_reference():
    from tiltsitl.base.layout import OUT, STATE

    x = np.zeros((4, STATE.size))
    log = np.zeros((4, 3, OUT.size))
    log[:, :, OUT.sp_pos_ned_m + 2] = -3.0
    x[1, 0] = np.nan
    log[2, 1, OUT.pos_ned_m] = 2 * sweep.DIVERGED_POS_M
    log[3, -1, OUT.on_ground] = 1.0
    assert sweep.outcomes(x, log) == [sweep.OK, sweep.DIVERGED, sweep.DIVERGED, sweep.CRASHED]


def test_the_shipped_sweep_missions_load_as_described():
    root = Path(__file__).resolve().parents[2] / "mission"
    inertia = mission.load(root / "sweep_inertia.toml")
    (run,) = inertia.runs
    assert run.initial.pos_ned_m == (0.0, 0.0, -3.0) and run.evaluation.settle_on == "attitude"
    assert "--vary SIM_J_SCALE=0.3:3:" in (root / "sweep_inertia.toml").read_text()
    dist = mission.load(root / "sweep_disturbance.toml")
    assert [r.name for r in dist.runs] == ["eso", "pid"]
    assert [r.params["CTL_TYPE"] for r in dist.runs] == [0.0, 1.0]
    assert all(r.params["SIM_DIST_TYPE"] == 1.0 for r in dist.runs)
    assert "--vary SIM_DIST_SCALE=0:5:" in (root / "sweep_disturbance.toml").read_text()


def test_a_vehicle_that_cannot_fly_is_named_with_its_parameters_and_the_others_complete(mission_file, tmp_path):
    """A chunk whose batch raises (here a vehicle built through the API with a name the registry does not
    know, which the command line would have refused) flies again vehicle by vehicle: the bad one is a
    failure that names it, the others are the rows they would have been alone."""
    (eso, _) = mission.load(mission_file).runs
    good = [sweep.Vehicle(0, eso, {"SIM_J_SCALE": 0.8}), sweep.Vehicle(2, eso, {"SIM_J_SCALE": 1.2})]
    bad = sweep.Vehicle(1, eso, {"SIM_J_SCALE": 1.0, "SIM_NOT_A_PARAM": 2.0})
    af = airframe.load()
    result = sweep.fly_chunk(af, sweep.Chunk(5, (good[0], bad, good[1])))
    assert [f["vehicle"] for f in result.failures] == [1]
    assert result.failures[0]["SIM_NOT_A_PARAM"] == 2.0 and "SIM_NOT_A_PARAM" in result.failures[0]["error"]
    assert "chunk 5 (vehicles 0..2, run eso) failed as one batch" in result.note
    assert [r["outcome"] for r in result.rows] == ["ok", sweep.FAILED, "ok"]
    alone = [sweep.fly_rows(af, [v])[0] for v in good]
    assert [result.rows[0], result.rows[2]] == alone
    out = tmp_path / "out"
    chunk_list = [sweep.Chunk(0, (good[0], bad, good[1]))]
    stream = io.StringIO()
    res = sweep.run_sweep(af, chunk_list, out, progress_stream=stream)
    assert "vehicle 1 (run eso, SIM_J_SCALE=1, SIM_NOT_A_PARAM=2) failed: ParamError" in stream.getvalue()
    assert len(res.rows) == 3 and len(res.failures) == 1
