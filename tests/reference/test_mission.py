"""Mission files: the shipped ones load and say what docs/cases.md describes; bad files fail clearly."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tiltsitl import runner
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.exitcodes import EXIT_USAGE
from tiltsitl.base.layout import SETPOINT
from tiltsitl.base.tomlfile import FileError
from tiltsitl.reference import mission, trajectory

MISSION_DIR = Path(__file__).resolve().parents[2] / "mission"
SHIPPED = sorted(MISSION_DIR.glob("*.toml"))

MINIMAL = """\
name = "demo"
duration_s = 5.0
[trajectory]
kind = "step"
position_ned_m = [0.0, 0.0, -3.0]
"""


def write(tmp_path: Path, text: str, name: str = "m.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def fails(tmp_path: Path, text: str, *fragments: str) -> str:
    """Load ``text``; it must fail with a FileError naming the file and every fragment."""
    path = write(tmp_path, text)
    with pytest.raises(FileError) as info:
        mission.load(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    for fragment in fragments:
        assert fragment in message, message
    return message


# --- the shipped missions ---------------------------------------------------------------------

def test_the_papers_cases_are_shipped():
    assert {p.stem for p in SHIPPED} >= {"gain_k", "gain_kp", "gain_kd", "case_a", "case_b", "case_c", "case_d"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_mission_loads_and_samples(path):
    m = mission.load(path)
    assert m.name == path.stem and m.description and m.runs
    assert len({r.name for r in m.runs}) == len(m.runs)
    for run in m.runs:
        assert re.fullmatch(r"[a-z0-9_-]+", run.name)
        rows = run.setpoints(np.linspace(0.0, run.duration_s, 101))
        assert rows.shape == (101, SETPOINT.size) and np.all(np.isfinite(rows))
        start, end = run.evaluation.window_s
        assert 0.0 <= start < (end if end is not None else run.duration_s) <= run.duration_s


def sweep(name: str, key: str) -> list[float]:
    return [r.params[key] for r in mission.load(MISSION_DIR / f"{name}.toml").runs]


@pytest.mark.parametrize("name, key", [("gain_k", "POS_K_Z"), ("gain_kp", "VEL_KP_Z"), ("gain_kd", "VEL_KD_Z")])
def test_gain_missions_step_z_to_3_m_from_the_ground_over_increasing_gains(name, key):
    values = sweep(name, key)
    assert len(values) >= 3 and values == sorted(values)
    for run in mission.load(MISSION_DIR / f"{name}.toml").runs:
        assert run.initial == trajectory.REST
        assert run.trajectory == trajectory.Step((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), 0.0)
        assert run.evaluation.settle_on == "position"


def test_case_a_is_the_circle_of_eq_54_with_and_without_feedforward():
    m = mission.load(MISSION_DIR / "case_a.toml")
    assert {r.name: r.params["CTL_FF_VEL"] for r in m.runs} == {"paper": 0.0, "feedforward": 1.0}
    run = m.runs[0]
    assert run.trajectory == trajectory.Circle((0.0, 0.0, -3.0), 5.0, 20.0, 5.0, (0.0, 0.0, 0.0))
    assert run.duration_s == 45.0 and run.evaluation.window_s == (25.0, 45.0)


def test_case_c_steps_to_the_papers_pose_under_the_papers_disturbances():
    m = mission.load(MISSION_DIR / "case_c.toml")
    assert {r.name: r.params["CTL_TYPE"] for r in m.runs} == {"eso": 0.0, "pid": 1.0}
    for run in m.runs:
        assert run.params["SIM_DIST_TYPE"] == 1.0 and run.initial == trajectory.REST
        rows = run.setpoints(np.array([0.0]))
        np.testing.assert_allclose(rows[0, SETPOINT["pos_ned_m"]], [0.0, 0.0, -3.0])
        np.testing.assert_allclose(np.degrees(m3.euler_from_quat(rows[0, SETPOINT["quat"]])), [10.0, 15.0, 20.0])
        assert run.duration_s == 20.0 and run.evaluation.window_s == (5.0, 20.0)


def test_case_d_rolls_10_degrees_in_hover_at_three_inertias():
    m = mission.load(MISSION_DIR / "case_d.toml")
    assert {r.name: r.params["SIM_J_SCALE"] for r in m.runs} == {"j050": 0.5, "j100": 1.0, "j150": 1.5}
    run = m.runs[0]
    assert run.initial.pos_ned_m == (0.0, 0.0, -3.0)
    rows = run.setpoints(np.array([0.9, 1.0]))
    np.testing.assert_allclose(np.degrees(m3.euler_from_quat(rows[:, SETPOINT["quat"]])), [[0, 0, 0], [10, 0, 0]],
                               atol=1e-12)
    assert run.evaluation.settle_on == "attitude" and run.evaluation.step_time_s == 1.0


# --- errors name the file, the key and what was expected ---------------------------------------

def test_a_typo_in_a_key_names_the_file_the_key_and_the_right_name(tmp_path):
    text = (MISSION_DIR / "case_c.toml").read_text().replace("duration_s = 20.0", "duraton_s = 20.0")
    fails(tmp_path, text, "duraton_s: unknown key; did you mean 'duration_s'?")


def test_an_unknown_parameter_names_the_run_and_the_close_name(tmp_path):
    text = (MISSION_DIR / "case_c.toml").read_text().replace("params = { CTL_TYPE = 1 }", "params = { VEL_KP_Q = 1 }")
    fails(tmp_path, text, "run[1].params.VEL_KP_Q: unknown parameter 'VEL_KP_Q'; did you mean ", "VEL_KP_X")


def test_a_parameter_out_of_range_names_the_key_and_the_range(tmp_path):
    fails(tmp_path, MINIMAL + "[params]\nVEL_KP_Z = 1e6\n", "params.VEL_KP_Z: ", "out of range [0, 500]")


@pytest.mark.parametrize("edit, fragments", [
    (('duration_s = 5.0', 'duration_s = "long"'), ("duration_s: expected a number",)),
    (('duration_s = 5.0', 'duration_s = 0'), ("duration_s: expected a number > 0",)),
    (('[0.0, 0.0, -3.0]', '[0.0, -3.0]'), ("trajectory.position_ned_m: expected a list of 3 numbers",)),
    (('kind = "step"', 'kind = "spiral"'), ("trajectory.kind: expected one of hold, step, circle, attitude-sweep",)),
    (('kind = "step"', 'kind = "circle"\nradius_m = 1\nperiod_s = 9'), ("trajectory.position_ned_m: unknown key",)),
    (('name = "demo"', 'name = 7'), ("name: expected a string",)),
])
def test_wrong_types_and_values_fail_with_the_key(tmp_path, edit, fragments):
    fails(tmp_path, MINIMAL.replace(*edit), *fragments)


@pytest.mark.parametrize("extra, fragments", [
    ('[params]\nCTL_TYPE = "pid"\n', ("params.CTL_TYPE: expected a number",)),
    ('[evaluation]\nsettle_on = "speed"\n', ("evaluation.settle_on: expected one of position, attitude, none, auto",)),
    ('[evaluation]\nwindow_s = [2, 9]\n', ("evaluation.window_s: expected [start, end]", "<= duration_s = 5")),
    ('[initial]\nposition_ned_m = [0, 0, 1]\n', ("initial.position_ned_m: expected z <= 0",)),
    ('[initial]\nattitude_deg = [0, 95, 0]\n', ("initial.attitude_deg: expected pitch in [-90, 90]",)),
    ('airframe = "nowhere.toml"\n', ("airframe: expected an airframe file",)),
])
def test_bad_values_in_optional_tables_fail_with_the_key(tmp_path, extra, fragments):
    text = extra + MINIMAL if not extra.startswith("[") else MINIMAL + extra
    fails(tmp_path, text, *fragments)


@pytest.mark.parametrize("name", ["Paper", "a/b", "run one", "", "x" * 65])
def test_run_names_are_validated_as_folder_names(tmp_path, name):
    fails(tmp_path, MINIMAL + f'[[run]]\nname = "{name}"\n', "run[0].name: expected 1 to 64 characters of [a-z0-9_-]")


def test_run_names_are_unique(tmp_path):
    fails(tmp_path, MINIMAL + '[[run]]\nname = "a"\n[[run]]\nname = "a"\n', "run[1].name: run name 'a' used twice")


def test_duration_is_required_somewhere(tmp_path):
    text = MINIMAL.replace("duration_s = 5.0\n", "") + '[[run]]\nname = "a"\nduration_s = 3\n[[run]]\nname = "b"\n'
    fails(tmp_path, text, "run[1].duration_s: missing")


def test_an_unknown_key_in_a_run_is_an_error(tmp_path):
    fails(tmp_path, MINIMAL + '[[run]]\nname = "a"\nparam = { CTL_TYPE = 1 }\n', "run[0].param: unknown key; did you mean 'params'?")


# --- merging ----------------------------------------------------------------------------------

def test_a_mission_without_runs_has_one_run_named_after_it(tmp_path):
    m = mission.load(write(tmp_path, MINIMAL))
    assert [r.name for r in m.runs] == ["demo"]
    run = m.runs[0]
    assert run.params == {} and run.duration_s == 5.0 and run.initial == trajectory.REST
    assert run.trajectory == trajectory.Step((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), 0.0)
    assert m.airframe_path is None and m.path == tmp_path / "m.toml"


def test_run_params_merge_over_the_shared_ones(tmp_path):
    text = MINIMAL + """\
[params]
POS_K_Z = 4.0
SIM_DIST_TYPE = 1
[[run]]
name = "a"
[[run]]
name = "b"
params = { POS_K_Z = 1.0, ctl_type = 1 }
"""
    a, b = mission.load(write(tmp_path, text)).runs
    assert a.params == {"POS_K_Z": 4.0, "SIM_DIST_TYPE": 1.0}
    assert b.params == {"POS_K_Z": 1.0, "SIM_DIST_TYPE": 1.0, "CTL_TYPE": 1.0}   # canonical names


def test_run_tables_merge_key_by_key_and_a_new_kind_replaces(tmp_path):
    text = MINIMAL.replace('kind = "step"', 'kind = "step"\nattitude_deg = [10, 0, 0]\nstep_time_s = 1.0') + """\
[evaluation]
window_s = [1, 5]
[[run]]
name = "later"
duration_s = 8.0
trajectory = { step_time_s = 2.0 }
evaluation = { settle_on = "attitude" }
[[run]]
name = "circle"
trajectory = { kind = "circle", radius_m = 2.0, period_s = 10.0, start_ned_m = [0, 0, -2] }
[[run]]
name = "aloft"
initial = { position_ned_m = [0, 0, -3] }
trajectory = { kind = "hold" }
"""
    later, circle, aloft = mission.load(write(tmp_path, text)).runs
    assert later.trajectory == trajectory.Step((0.0, 0.0, -3.0), (math.radians(10), 0.0, 0.0), 2.0)
    assert later.duration_s == 8.0 and later.evaluation.window_s == (1.0, 5.0)
    assert later.evaluation.settle_on == "attitude" and later.evaluation.step_time_s == 2.0  # from the step
    assert circle.trajectory == trajectory.Circle((0.0, 0.0, -2.0), 2.0, 10.0, 0.0, (0.0, 0.0, 0.0))
    assert aloft.initial.pos_ned_m == (0.0, 0.0, -3.0)
    assert aloft.trajectory == trajectory.Hold((0.0, 0.0, -3.0), (0.0, 0.0, 0.0))  # omitted: the initial pose


def test_errors_in_a_run_override_name_the_run(tmp_path):
    fails(tmp_path, MINIMAL + '[[run]]\nname = "a"\ntrajectory = { step_tme_s = 2 }\n',
          "run[0].trajectory.step_tme_s: unknown key; did you mean 'step_time_s'?")


def test_the_airframe_path_is_relative_to_the_mission_file(tmp_path):
    (tmp_path / "frames").mkdir()
    shutil.copy(Path(mission.__file__).parents[1] / "data" / "paper_airframe.toml", tmp_path / "frames" / "f.toml")
    (tmp_path / "missions").mkdir()
    m = mission.load(write(tmp_path, 'airframe = "../frames/f.toml"\n' + MINIMAL, "missions/m.toml"))
    assert m.airframe_path == (tmp_path / "frames" / "f.toml").resolve()


# --- missions by name: the shipped ones, one resolver ---------------------------------------------

def test_the_shipped_missions_are_the_files_of_the_mission_folder():
    """What the package ships (tiltsitl/missions, found through importlib.resources) is mission/ itself."""
    found = mission.shipped()
    assert list(found) == sorted(p.stem for p in SHIPPED)
    for p in SHIPPED:
        assert found[p.stem].read_bytes() == p.read_bytes()


def test_an_editable_install_finds_them_from_any_folder(tmp_path):
    """This suite's venv is an editable install (make): from an empty folder outside the checkout the
    names resolve, to the files of mission/."""
    code = "from tiltsitl.reference import mission; print(mission.resolve('case_c'))"
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120,
                         check=True).stdout
    assert Path(out.strip()).samefile(MISSION_DIR / "case_c.toml")


def test_a_bare_name_is_a_shipped_mission_with_or_without_toml(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for spec in ("case_c", "case_c.toml"):
        assert mission.resolve(spec).samefile(MISSION_DIR / "case_c.toml")
    assert mission.load(mission.resolve("sweep_inertia")).name == "sweep_inertia"


def test_a_file_that_exists_wins_over_the_shipped_name(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    write(tmp_path, MINIMAL, "case_c.toml")
    assert mission.resolve("case_c.toml") == Path("case_c.toml")
    assert mission.load(mission.resolve("case_c.toml")).name == "demo"
    assert mission.resolve(tmp_path / "case_c.toml") == tmp_path / "case_c.toml"


@pytest.mark.parametrize("spec, what, near", [
    ("case_q", "no such mission file, nor a shipped mission", "did you mean case_"),
    ("mission/case_c.toml", "no such mission file, nor a shipped mission", "did you mean case_c"),
    ("elsewhere", "no such mission file, nor a shipped mission", None),
    (".", "a folder, not a mission file", None),
])
def test_an_unknown_mission_lists_the_shipped_names_and_the_close_ones(tmp_path, monkeypatch, spec, what, near):
    monkeypatch.chdir(tmp_path)  # outside the checkout: mission/case_c.toml is no file here
    with pytest.raises(FileError) as info:
        mission.resolve(spec)
    message = str(info.value)
    assert message.startswith(f"{spec}: {what}"), message
    assert f"(shipped missions: {', '.join(sorted(p.stem for p in SHIPPED))})" in message
    assert (near in message) if near else ("did you mean" not in message), message


def run_cli(main, argv, capsys) -> tuple[int, str]:
    code = main(argv)
    return code, capsys.readouterr().err


@pytest.mark.parametrize("command", ["simulate", "sweep", "fly", "demo"])
def test_every_command_resolves_its_mission_argument(tmp_path, monkeypatch, capsys, command):
    """A misspelt name: exit 2 with the close shipped names; a shipped name: it is read (the unknown run is
    the next error, before anything is simulated or any link opened)."""
    monkeypatch.chdir(tmp_path)
    from gcs import cli as gcs_cli  # the commands of the ground station (tests may import any layer)
    from gcs import demo
    from tiltsitl import cli

    def argv(name: str, run: str) -> tuple:
        vary = ["--vary", "SIM_J_SCALE=1:2:2"]
        return {"simulate": (cli.main, ["simulate", name, "--run", run, "--out", "o"]),
                "sweep": (cli.main, ["sweep", name, "--run", run, *vary, "--out", "o"]),
                "fly": (gcs_cli.main, ["fly", name, "--run", run, "--connect", "udpin:127.0.0.1:0"]),
                "demo": (demo.main, ["--mission", name, "--out", "o"])}[command]

    code, err = run_cli(*argv("case_cc", "eso"), capsys)
    assert code == EXIT_USAGE and "case_cc: no such mission file" in err and "did you mean case_c" in err, err
    if command != "demo":  # the demo has no --run: it flies every run
        code, err = run_cli(*argv("case_c", "nope"), capsys)
        assert code == EXIT_USAGE and "no run named nope; runs are eso, pid" in err, err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


# --- the airframe: a file or a table over the paper's vehicle -------------------------------------

PAPER = airframe.load()


def with_airframe(table: str, runs: str = "") -> str:
    return MINIMAL + table + runs


def test_an_airframe_table_overrides_the_papers_vehicle_key_by_key(tmp_path):
    text = with_airframe("[airframe]\nname = \"light\"\n[airframe.limits]\nmotor_max_rad_s = 600.0\n"
                         "[airframe.body]\nmass_kg = 2.0\n")
    m = mission.load(write(tmp_path, text))
    assert m.airframe == dataclasses.replace(PAPER, name="light", motor_max_rad_s=600.0, mass_kg=2.0)
    assert m.airframe_path is None


def test_no_airframe_is_the_papers_and_a_file_is_read(tmp_path):
    assert mission.load(write(tmp_path, MINIMAL)).airframe == PAPER
    frame = (airframe.PAPER.read_text()).replace("motor_max_rad_s = 1300.0", "motor_max_rad_s = 900.0")
    write(tmp_path, frame, "f.toml")
    assert mission.load(write(tmp_path, 'airframe = "f.toml"\n' + MINIMAL)).airframe == \
        dataclasses.replace(PAPER, motor_max_rad_s=900.0)


@pytest.mark.parametrize("table, fragments", [
    ("[airframe.limits]\nmotor_max_rdd_s = 600.0\n",
     ("airframe.limits.motor_max_rdd_s: unknown key; did you mean 'motor_max_rad_s'?",)),
    ("[airframe.limit]\nmotor_max_rad_s = 600.0\n", ("airframe.limit: unknown key; did you mean 'limits'?",)),
    ("[airframe]\nmass = 2.0\n", ("airframe.mass: unknown key",)),
    ("[airframe.limits]\nmotor_max_rad_s = -5.0\n", ("airframe.limits.motor_max_rad_s: expected a finite number in [0, inf]",)),
    ("[airframe.body]\ninertia_kg_m2 = [0.02, 0.02]\n", ("airframe.body.inertia_kg_m2: expected a list of 3 numbers",)),
    ("[airframe]\nlimits = 5\n", ("airframe.limits: expected a table, got 5",)),
    ("[airframe.limits]\ntilt_min_deg = 30.0\ntilt_max_deg = 10.0\n",
     ("airframe.limits.tilt_max_deg: must exceed tilt_min_deg = 30, got 10",)),
    ("[airframe.limits]\nmotor_min_rad_s = 1400.0\n", ("airframe.limits.motor_max_rad_s: must exceed motor_min_rad_s = 1400",)),
])
def test_a_bad_airframe_override_names_the_mission_file_and_the_key(tmp_path, table, fragments):
    fails(tmp_path, with_airframe(table), *fragments)


def test_an_airframe_that_is_neither_a_name_nor_a_table_is_an_error(tmp_path):
    fails(tmp_path, "airframe = 3\n" + MINIMAL, "airframe: expected an airframe file name or a table of overrides, got 3")


def test_the_override_is_what_the_run_flies(tmp_path):
    """The step to 3 m needs well over hover thrust at first (n max 551 rad/s with the paper's 1300 limit,
    case c): capped at 470 rad/s by the override, the motors stay at the cap, not above."""
    text = with_airframe("[airframe.limits]\nmotor_max_rad_s = 470.0\n").replace("duration_s = 5.0", "duration_s = 1.0")
    (result,) = runner.execute(mission.load(write(tmp_path, text)), tmp_path / "o", plots=False, progress=None)
    assert result.metrics["motor_speed_max_rad_s"] == pytest.approx(470.0, abs=0.5)
    assert result.metrics["saturated_fraction"] > 0.0


# --- a vehicle that cannot hover is refused before any run ----------------------------------------

# Closed form, the paper's vehicle: m g = 2.274 x 9.81 = 22.31 N; four rotors need kf n^2 = m g / 4, so
# n = sqrt(m g / (4 kf)) = 424.29 rad/s; three rotors (a failed motor) sqrt(4/3) times that, 489.92 rad/s;
# twice the mass sqrt(2) times, 600.03 rad/s.
HOVER_4_RAD_S, HOVER_3_RAD_S, HOVER_4_2M_RAD_S = 424.29, 489.92, 600.03


def test_the_hover_speed_is_the_closed_form():
    assert PAPER.hover_speed_rad_s(4) == pytest.approx(HOVER_4_RAD_S, abs=0.005)
    assert PAPER.hover_motor_rad_s == PAPER.hover_speed_rad_s(4)
    assert PAPER.hover_speed_rad_s(3) == pytest.approx(HOVER_3_RAD_S, abs=0.005)
    assert PAPER.hover_speed_rad_s(4, mass_scale=2.0) == pytest.approx(HOVER_4_2M_RAD_S, abs=0.005)


@pytest.mark.parametrize("params, need, rotors", [
    ("", HOVER_4_RAD_S, 4),
    ("params = { SIM_MOT_FAIL = 2 }\n", HOVER_3_RAD_S, 3),
    ("params = { SIM_MASS_SCALE = 2.0 }\n", HOVER_4_2M_RAD_S, 4),
])
def test_an_override_too_weak_to_hover_is_refused_with_the_thrust_it_needs(tmp_path, params, need, rotors):
    def mission_text(n_max: float) -> str:
        return with_airframe(f"[airframe.limits]\nmotor_max_rad_s = {n_max}\n", f'[[run]]\nname = "a"\n{params}')

    weight = (2.0 if "MASS" in params else 1.0) * 2.274 * 9.81
    message = fails(tmp_path, mission_text(round(need - 0.02, 2)), "airframe: run 'a'", f"cannot hover on {rotors} rotors",
                    "the weight is ", f"= {weight:.2f} N", f"hover needs {weight / rotors:.2f} N per rotor",
                    f"n_max >= {need:.2f} rad/s")
    assert ("motor 2 failed" in message) == (rotors == 3)
    assert mission.load(write(tmp_path, mission_text(round(need + 0.02, 2)))).airframe.motor_max_rad_s == \
        pytest.approx(need + 0.02)


def test_the_papers_vehicle_hovers_on_three_rotors_at_five_times_its_mass():
    """The registry's extremes (SIM_MASS_SCALE <= 5, one failed motor) never refuse the paper's vehicle:
    3 x 3.098e-5 x 1300^2 = 157.1 N >= 5 x 22.31 N = 111.5 N."""
    airframe.check_hover(PAPER, 3, 5.0)
    with pytest.raises(ValueError, match="cannot hover on 3 rotors"):
        airframe.check_hover(dataclasses.replace(PAPER, motor_max_rad_s=0.5 * 1300.0), 3, 5.0)


CONTROLLED = """name = "ctl"
duration_s = 1.0
controller = "laws/pd.py"
[params]
TPL_KP = 5.0
[trajectory]
kind = "hold"
[[run]]
name = "pd"
[[run]]
name = "geo"
controller = "laws/se3.py"
params = { GEO_KX = 3.0 }
"""


def test_a_mission_names_its_controller_at_the_top_and_per_run_relative_to_itself(tmp_path):
    from tiltsitl.control import user   # the controllers' loader, given to the mission as its readers give it

    examples = Path(__file__).resolve().parents[2] / "examples" / "controllers"
    (tmp_path / "laws").mkdir()
    shutil.copy(examples / "template.py", tmp_path / "laws" / "pd.py")
    shutil.copy(examples / "se3.py", tmp_path / "laws" / "se3.py")
    m = mission.load(write(tmp_path, CONTROLLED), controllers=user.load)
    pd, geo = m.runs
    assert pd.controller == f"{tmp_path / 'laws' / 'pd.py'}:CONTROLLER" and pd.params["TPL_KP"] == 5.0
    assert geo.controller == f"{tmp_path / 'laws' / 'se3.py'}:CONTROLLER" and geo.params["GEO_KX"] == 3.0
    assert m.flown_by(None) is m and {r.controller for r in m.flown_by(geo.controller).runs} == {geo.controller}
    with pytest.raises(FileError, match=r"m\.toml: controller: .*no such file: .*laws/none\.py"):
        mission.load(write(tmp_path, CONTROLLED.replace("laws/pd.py", "laws/none.py")), controllers=user.load)


def test_a_reader_of_built_in_controllers_only_refuses_a_mission_that_names_one(tmp_path):
    with pytest.raises(FileError, match="controller.*built-in controllers only"):
        mission.load(write(tmp_path, CONTROLLED))
