"""The MAVSDK examples runner itself (``bench/mavsdk_examples.py``), without the network and without
MAVSDK's scripts: its rewrite of the connection line on tiny example scripts written here (only those
lines change, and what comes out still compiles), its judging, its table, its stopping of a script that
hangs (and of what the script started), and its command line on a directory and on a git checkout of such
scripts (``--list``, exit codes). The full run of MAVSDK's
examples against the server is not part of the suite (``python -m bench.mavsdk_examples``)."""

from __future__ import annotations

import difflib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from bench import mavsdk_examples as mx
from bench.mavsdk_example_specs import GRPC, GRPC_SPECS, NATIVE, NATIVE_SPECS, Spec, specs_for

URL = "udpin://127.0.0.1:25001"

GRPC_SCRIPT = '''\
import asyncio
from mavsdk import System
from mavsdk.offboard import OffboardError
import mavsdk


async def run():
    drone = System()
    await drone.connect(system_address="udpin://0.0.0.0:14540")
    print("connect with udpin://0.0.0.0:14540 or serial:///dev/ttyACM0:57600")  # a help text stays
    other = System(mavsdk_server_address="localhost", port=50051)
    await other.connect(system_address='serial:///dev/ttyACM0:57600')
    third = System(sysid=1)
    await third.connect()


asyncio.run(run())
'''

NATIVE_SCRIPT = '''\
import asyncio
from mavsdk.asyncio import Mavsdk, Configuration, ComponentType


async def main():
    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    await mavsdk.add_any_connection("udpin://0.0.0.0:14540")
    print("For example, to connect to the simulator use URL: udpin://0.0.0.0:14540")


asyncio.run(main())
'''


def changed_lines(before: str, after: str) -> dict[int, str]:
    """Line number (1-based, of ``before``) -> its new text, for every line the rewrite replaced."""
    out = {}
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(None, before.splitlines(), after.splitlines()).get_opcodes():
        assert tag in ("equal", "replace") and i2 - i1 == j2 - j1, "the rewrite adds or removes lines"
        if tag == "replace":
            out.update({i1 + k + 1: after.splitlines()[j1 + k] for k in range(i2 - i1)})
    return out


def test_a_grpc_script_changes_only_in_its_connection_imports_and_server_port_lines():
    after, changes = mx.rewrite(GRPC_SCRIPT, URL, grpc_port=40123, grpc_import=True)
    compile(after, "example.py", "exec")
    assert changed_lines(GRPC_SCRIPT, after) == {
        2: "from mavsdk_grpc import System",
        3: "from mavsdk_grpc.offboard import OffboardError",
        4: "import mavsdk_grpc as mavsdk",
        8: "    drone = System(port=40123)",
        9: f'    await drone.connect(system_address="{URL}")',
        11: "    other = System(port=40123)",
        12: f"    await other.connect(system_address='{URL}')",
        13: "    third = System(sysid=1, port=40123)",
        14: f'    await third.connect(system_address="{URL}")',
    }
    assert changes == [f"2 connection URL(s) -> {URL}", f"1 connect() -> connect({URL})",
                       "3 System(...) -> mavsdk_server on port 40123", "3 import(s) mavsdk -> mavsdk_grpc"]


def test_a_grpc_script_for_an_interpreter_with_the_old_mavsdk_keeps_its_imports():
    after, _ = mx.rewrite(GRPC_SCRIPT, URL, grpc_port=40123, grpc_import=False)
    assert set(changed_lines(GRPC_SCRIPT, after)) == {8, 9, 11, 12, 13, 14}


def test_a_native_script_changes_only_in_its_connection_url():
    after, changes = mx.rewrite(NATIVE_SCRIPT, URL, grpc_port=40123, grpc_import=True)
    assert changed_lines(NATIVE_SCRIPT, after) == {7: f'    await mavsdk.add_any_connection("{URL}")'}
    assert changes == [f"1 connection URL(s) -> {URL}"]
    assert mx.flavour(NATIVE_SCRIPT) == NATIVE and mx.flavour(GRPC_SCRIPT) == GRPC


def test_arguments_fill_in_the_url_and_the_run_directory(tmp_path):
    spec = Spec("upload_params", args=("{url}", "{dir}/vehicle.params", "get_all"))
    assert mx.arguments(spec, URL, tmp_path) == [URL, f"{tmp_path}/vehicle.params", "get_all"]
    served = Spec("logfile_download", server_args=("--log-dir", "{dir}/log"))
    assert mx.arguments(served, URL, tmp_path, served.server_args) == ["--log-dir", f"{tmp_path}/log"]


def test_a_download_must_be_a_copy_of_the_served_file(tmp_path):
    spec = Spec("logfile_download", files={"log/a.ulg": "x"}, copies={"log-*.ulog": "log/a.ulg"})
    (tmp_path / "log").mkdir()
    (tmp_path / "log" / "a.ulg").write_bytes(b"served bytes")
    assert mx.copies_differ(spec, tmp_path) == "wrote no log-*.ulog"
    (tmp_path / "log-1.ulog").write_bytes(b"served byte")
    assert mx.copies_differ(spec, tmp_path) == "log-1.ulog differs from log/a.ulg"
    (tmp_path / "log-1.ulog").write_bytes(b"served bytes")
    assert mx.copies_differ(spec, tmp_path) == "" and mx.copies_differ(Spec("x"), tmp_path) == ""


TRACEBACK = '''\
Traceback (most recent call last):
  File "/tmp/x/goto.py", line 51, in <module>
    asyncio.run(run())
mavsdk_grpc.action.ActionError: COMMAND_DENIED: 'Command Denied'; origin: goto_location(); params: ()
'''


def test_the_first_error_line_is_the_exception_of_a_traceback_else_the_first_line_that_says_error():
    assert mx.first_error("-- Arming\n", TRACEBACK).startswith("mavsdk_grpc.action.ActionError: COMMAND_DENIED")
    assert mx.first_error("-- Arming\nStarting offboard mode failed with error code: NO_SETPOINT_SET\n", "") == \
        "Starting offboard mode failed with error code: NO_SETPOINT_SET"
    assert mx.first_error("all fine\n", "") == ""
    assert mx.first_error("", "Traceback (most recent call last):\n  File \"x.py\", line 1\nMissionError: "
                              "INVALID_ARGUMENT; params: (<mavsdk_grpc.mission.MissionPlan object at 0x7f44074a0650>,)\n") \
        == "MissionError: INVALID_ARGUMENT; params: (<...>,)"
    coloured = "\x1b[34m[07:57:53|Info ] \x1b[0mMAVSDK v4.1.0\n\x1b[31m[07:59:00|Error] \x1b[0mWrong type in param set\n"
    assert mx.first_error("", coloured) == "[07:59:00|Error] Wrong type in param set"


def test_the_server_events_are_its_timestamped_console_lines():
    console = ["tiltsitl serve: system 1, airframe 'paper'\n", "  Ctrl-C or SIGTERM stops\n",
               "[     2.024] mission item 2: DO_WINCH (42600) unsupported: upload refused, old plan kept\n",
               "tiltsitl serve: stopped at t = 2.147 s\n"]
    assert mx.server_events(console) == ["[     2.024] mission item 2: DO_WINCH (42600) unsupported: upload refused, "
                                         "old plan kept"]


@pytest.mark.parametrize("spec, exit_code, timed_out, stdout, stderr, state, landed, result, why", [
    (Spec("a", expect=(r"Done",)), 0, False, "-- Done\n", "", mx.VehicleState(), False, mx.PASS, ""),
    (Spec("a", expect=(r"Done",)), 0, False, "-- Arming\n", "", mx.VehicleState(), False, mx.FAIL,
     "output lacks /Done/"),
    (Spec("a"), 1, False, "", TRACEBACK, mx.VehicleState(), False, mx.FAIL,
     "mavsdk_grpc.action.ActionError: COMMAND_DENIED: 'Command Denied'; origin: goto_location(); params: ()"),
    (Spec("a", flight_s=10), None, True, "", "", mx.VehicleState(), False, mx.FAIL, "still running after 35 s"),
    (Spec("a", runs_forever=True, expect=(r"FlightMode: HOLD",)), None, True, "FlightMode: HOLD\n", "",
     mx.VehicleState(), False, mx.PASS, ""),
    (Spec("a", runs_forever=True, flight_s=10), 0, False, "", "", mx.VehicleState(), False, mx.FAIL,
     "exited with 0 before its 10 s"),
    (Spec("a", climb_m=5.0), 0, False, "", "", mx.VehicleState(max_climb_m=2.5), False, mx.FAIL,
     "climbed 2.5 m, expected 5 m"),
    (Spec("a", modes=("OFFBOARD",)), 0, False, "", "", mx.VehicleState(modes=["LOITER"]), False, mx.FAIL,
     "never in OFFBOARD (modes seen: LOITER)"),
    (Spec("a", lands=True), 0, False, "", "", mx.VehicleState(armed=True), False, mx.FAIL,
     f"still armed {mx.LAND_GRACE_S:g} s after the example ended"),
    (Spec("a", climb_m=2.0, modes=("TAKEOFF",), lands=True), 0, False, "", "",
     mx.VehicleState(max_climb_m=2.4, modes=["LOITER", "TAKEOFF", "LAND"]), True, mx.PASS, ""),
])
def test_judge(spec, exit_code, timed_out, stdout, stderr, state, landed, result, why):
    assert mx.judge(spec, exit_code, timed_out, stdout, stderr, state, landed) == (result, why)


def test_px4_modes_are_named_as_a_client_names_them():
    # PX4 px4_custom_mode.h: custom_mode = main << 16 | sub << 24
    assert [mx.mode_name(m) for m in (4 << 16 | 3 << 24, 4 << 16 | 8 << 24, 3 << 16, 3 << 16 | 1 << 24, 6 << 16)] == \
        ["LOITER", "FOLLOWME", "POSCTL", "POSCTL.ORBIT", "OFFBOARD"]


ROWS = [mx.Row("takeoff_and_land", True, mx.PASS, 16.72),
        mx.Row("goto", True, mx.FAIL, 80.0, "ActionError: COMMAND_DENIED | geofence"),
        mx.Row("camera", False, mx.NOT_APPLICABLE, None, "needs a camera")]


def test_the_table_has_one_aligned_row_per_run_and_counts_the_applicable_ones():
    lines = mx.table(ROWS).splitlines()
    assert len(lines) == 2 + len(ROWS) + 1
    result_col = lines[0].index("result")
    assert [line[result_col:].split()[0] for line in lines[2:5]] == ["pass", "FAIL", "n/a"]
    assert lines[3].split()[:4] == ["goto", "yes", "FAIL", "80.0"] and lines[3].endswith(ROWS[1].error)
    assert lines[-1] == "1 of 2 applicable examples passed (1 not applicable)"


def test_the_table_is_written_as_json_and_markdown(tmp_path):
    js, md = mx.write(ROWS, tmp_path / "sub" / "examples", "MAVSDK examples from here")
    data = json.loads(js.read_text())
    assert [r["example"] for r in data["rows"]] == ["takeoff_and_land", "goto", "camera"]
    assert data["rows"][1]["error"] == ROWS[1].error and data["summary"].startswith("1 of 2")
    table_lines = [line for line in md.read_text().splitlines() if line.startswith("| ")]
    assert len(table_lines) == 2 + len(ROWS)   # the header, its rule, the rows
    assert table_lines[3] == "| goto | yes | FAIL | 80.0 | ActionError: COMMAND_DENIED \\| geofence |"


def test_every_spec_names_its_script_once_per_row_and_says_why_it_does_not_apply():
    for specs in (GRPC_SPECS, NATIVE_SPECS):
        rows = [s.row for s in specs]
        assert len(rows) == len(set(rows))
        assert all(s.applicable == (s.why_not == "") for s in specs)
    assert specs_for("a_new_example", GRPC) == [Spec("a_new_example", flight_s=60.0)]


@pytest.fixture
def examples_dir(tmp_path):
    d = tmp_path / "examples"
    (d / "asyncio").mkdir(parents=True)
    (d / "takeoff_and_land.py").write_text(GRPC_SCRIPT)
    (d / "camera.py").write_text(GRPC_SCRIPT)
    (d / "asyncio" / "params.py").write_text(NATIVE_SCRIPT)
    return d


def test_list_names_every_run_and_why_some_do_not_apply(examples_dir, capsys):
    assert mx.main(["--examples", str(examples_dir), "--list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == [
        "asyncio/params[get_all]", "asyncio/params[get]", "asyncio/params[set_int]", "asyncio/params[set_float]",
        "camera", "takeoff_and_land"]
    assert "n/a: needs a MAVLink camera" in out[4] and out[5].split()[1:] == ["grpc", "applicable"]


def test_list_extracts_the_examples_from_a_git_checkout(examples_dir, tmp_path, capsys):
    repo = examples_dir.parent
    git = ["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", "-c", "commit.gpgsign=false"]
    subprocess.run(git[:3] + ["init", "-q"], check=True)
    subprocess.run(git + ["add", "examples"], check=True)
    subprocess.run(git + ["commit", "-q", "-m", "examples"], check=True)
    subprocess.run(git + ["tag", "v1"], check=True)
    assert mx.main(["--checkout", str(repo), "--ref", "v1", "--subdir", "examples", "--only", "camera", "--list"]) == 0
    assert capsys.readouterr().out.split()[:2] == ["camera", "grpc"]


def test_bad_usage_exits_2_with_a_message(examples_dir, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert mx.main(["--examples", str(tmp_path / "empty"), "--list"]) == 2
    assert "no *.py example scripts" in capsys.readouterr().err
    assert mx.main(["--examples", str(examples_dir), "--only", "nope", "--list"]) == 2
    assert "no example named nope" in capsys.readouterr().err
    assert mx.main(["--checkout", str(tmp_path / "empty"), "--list"]) == 2
    assert capsys.readouterr().err.startswith("mavsdk_examples: ")
    with pytest.raises(SystemExit) as e:
        mx.main([])
    assert e.value.code == 2


STUCK_SCRIPT = '''\
import subprocess, sys, threading, time
child = subprocess.Popen(["sleep", "60"])           # as mavsdk_server is, in the example's process group
print(child.pid, flush=True)
threading.Thread(target=time.sleep, args=(60,)).start()   # a thread that keeps the interpreter from exiting
raise RuntimeError("COMMAND_DENIED")
'''


def running(pid: int) -> bool:
    """The process is there and not a zombie (a killed orphan waits for init to reap it)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_script_stuck_after_its_traceback_is_stopped_with_what_it_started(tmp_path, monkeypatch):
    monkeypatch.setattr(mx, "HUNG_AFTER_TRACEBACK_S", 0.5)
    (tmp_path / "stuck.py").write_text(STUCK_SCRIPT)
    out, err = tmp_path / "out.txt", tmp_path / "err.txt"
    with open(out, "w") as fo, open(err, "w") as fe:
        proc = subprocess.Popen([sys.executable, "stuck.py"], cwd=tmp_path, stdout=fo, stderr=fe,
                                start_new_session=True)
        try:
            assert mx._wait(proc, 30.0, err) == (mx.HUNG, False)
        finally:
            mx._stop_group(proc)
    child = int(out.read_text().split()[0])
    assert proc.poll() is not None and not running(child)
    assert mx.first_error("", err.read_text()).startswith("RuntimeError: COMMAND_DENIED")


def test_a_script_that_runs_on_is_timed_out(tmp_path):
    (tmp_path / "forever.py").write_text("import time\nprint('FlightMode: HOLD', flush=True)\ntime.sleep(60)\n")
    with open(tmp_path / "err.txt", "w") as fe:
        proc = subprocess.Popen([sys.executable, "forever.py"], cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=fe,
                                start_new_session=True)
        try:
            assert mx._wait(proc, 1.0, tmp_path / "err.txt") == (None, True)
        finally:
            mx._stop_group(proc)
    assert proc.poll() is not None
