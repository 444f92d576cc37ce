"""``tilt-gcs plan``: QGroundControl .plan and QGC WPL 110 files read and written (pure), and
upload / download / clear against the real ``tiltsitl serve`` over UDP on 127.0.0.1."""

import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import SIGINT_IGNORED, Gcs, Server, free_udp_port

from gcs.plan import FENCE, MISSION, RALLY, Plan, PlanError, moved, read_plan, write_plan
from tiltsitl.analysis import flightlog
from tiltsitl.base.geodesy import Home
from tiltsitl.mavlink.plan_item import PLACE_FRAMES, PlanItem, place_ned

pytestmark = pytest.mark.slow(30)  # about 30 s on an idle machine: started early in a parallel run

C = mavlink
ROOT = Path(__file__).resolve().parents[2]
SQUARE = ROOT / "tests" / "data" / "square.plan"


def test_a_qgroundcontrol_plan_reads_as_mission_fence_and_rally_items():
    plan = read_plan(SQUARE)
    doc = json.loads(SQUARE.read_text())
    assert [it.command for it in plan.mission] == [i["command"] for i in doc["mission"]["items"]]
    first = doc["mission"]["items"][1]["params"]
    assert (plan.mission[1].x, plan.mission[1].y) == (round(first[4] * 1e7), round(first[5] * 1e7))
    assert math.isnan(plan.mission[0].params[3])      # QGroundControl's null: NaN
    assert [it.command for it in plan.fence] == [C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION] * 4
    assert {it.params[0] for it in plan.fence} == {4.0}
    assert [it.command for it in plan.rally] == [C.MAV_CMD_NAV_RALLY_POINT]


def test_do_jump_targets_are_doJumpIds_in_a_plan_and_seqs_on_the_wire(tmp_path):
    doc = json.loads(SQUARE.read_text())
    doc["mission"]["items"][1]["doJumpId"] = 7
    doc["mission"]["items"].insert(3, {"type": "SimpleItem", "doJumpId": 9, "autoContinue": True, "command": 177,
                                       "frame": 2, "params": [7, 2, 0, 0, 0, 0, 0]})
    path = tmp_path / "jump.plan"
    path.write_text(json.dumps(doc))
    plan = read_plan(path)
    assert plan.mission[3].params[:2] == (1.0, 2.0)   # doJumpId 7 is the item at seq 1
    write_plan(tmp_path / "back.plan", plan)
    assert json.loads((tmp_path / "back.plan").read_text())["mission"]["items"][3]["params"][0] == 2  # seq 1 + 1


def test_plan_and_wpl_files_round_trip(tmp_path):
    plan = read_plan(SQUARE)
    write_plan(tmp_path / "a.plan", plan)
    again = read_plan(tmp_path / "a.plan")
    for a, b in ((plan.mission, again.mission), (plan.fence, again.fence), (plan.rally, again.rally)):
        assert [(i.command, i.frame, i.x, i.y, i.z) for i in a] == [(i.command, i.frame, i.x, i.y, i.z) for i in b]
    write_plan(tmp_path / "a.waypoints", plan)
    text = (tmp_path / "a.waypoints").read_text()
    assert text.startswith("QGC WPL 110\n0\t0\t3\t22\t")
    wpl = read_plan(tmp_path / "a.waypoints")
    assert wpl.types == (MISSION,)
    assert [(i.command, i.x, i.y) for i in wpl.mission] == [(i.command, i.x, i.y) for i in plan.mission]


def test_a_local_frame_item_of_a_wpl_file_is_metres_x_1e4_on_the_wire(tmp_path):
    """Every local MAV_FRAME (LOCAL_FRD, BODY_FRD, as LOCAL_NED) carries metres x 1e4 in MISSION_ITEM_INT
    (plan_item.LOCAL_FRAMES); a global one degrees x 1e7. Written back, the file says the metres again."""
    path = tmp_path / "local.waypoints"
    path.write_text("QGC WPL 110\n0 0 20 16 0 0 0 0 1.5 -2.25 -3 1\n1 0 12 16 0 0 0 0 0.5 4 -3 1\n"
                    "2 0 3 16 0 0 0 0 47.5 8.5 3 1\n")
    items = read_plan(path).mission
    assert [(it.x, it.y) for it in items] == [(15000, -22500), (5000, 40000), (475000000, 85000000)]
    write_plan(tmp_path / "back.waypoints", read_plan(path))
    assert [line.split("\t")[8:10] for line in (tmp_path / "back.waypoints").read_text().splitlines()[1:3]] == [
        ["1.50000000", "-2.25000000"], ["0.50000000", "4.00000000"]]


@pytest.mark.parametrize("text, words", [
    ("QGC WPL 110\n0 0 3 16 0 0 0 0 47.1 8.5\n", "expected 12 fields"),
    ("QGC WPL 110\n0 0 3 16 0 0 0 zero 47.1 8.5 3 1\n", "not a number"),
    ('{"fileType": "Plan", "mission": {"items": [{"type": "ComplexItem", "complexItemType": "survey"}]}}',
     "'survey' items are not supported"),
    ('{"fileType": "Plan", "mission": {"items": [{"type": "SimpleItem", "command": 16, "params": [0, 0]}]}}',
     "params must be a list of 7"),
    ('{"fileType": "Plan", "geoFence": {"polygons": [{"polygon": [[1, 2], [3, 4]]}]}}', "at least 3"),
    ("hello", "neither a QGroundControl .plan"),
])
def test_bad_files_are_refused_naming_what_and_where(tmp_path, text, words):
    path = tmp_path / "bad.plan"
    path.write_text(text)
    with pytest.raises(PlanError, match=words.replace("(", r"\(")):
        read_plan(path)


def gcs(*args):
    return subprocess.run([sys.executable, "-m", "gcs.cli", "plan", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=120)


def test_upload_download_and_clear_against_the_real_server(tmp_path):
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "2") as srv:
        url = f"udpin:127.0.0.1:{port}"
        up = gcs("upload", str(SQUARE), "--connect", url)
        assert up.returncode == 0, up.stderr
        assert "mission: 5 items uploaded" in up.stdout and "fence: 4" in up.stdout and "rally: 1" in up.stdout
        down = gcs("download", str(tmp_path / "got.plan"), "--connect", url)
        assert down.returncode == 0, down.stderr
        got, sent = read_plan(tmp_path / "got.plan"), read_plan(SQUARE)
        for t in (MISSION, FENCE, RALLY):
            assert [(i.command, i.x, i.y) for i in got.of_type(t)] == [(i.command, i.x, i.y) for i in sent.of_type(t)]
        bad = Plan([PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_SPLINE_WAYPOINT, (0, 0, 0, 0),
                             473977420, 85455940, 3.0)], [], [], (MISSION,))
        write_plan(tmp_path / "bad.waypoints", bad)
        refused = gcs("upload", str(tmp_path / "bad.waypoints"), "--connect", url)
        assert refused.returncode == 2 and "MAV_MISSION_UNSUPPORTED" in refused.stderr
        assert "NAV_SPLINE_WAYPOINT" in refused.stderr
        cleared = gcs("clear", "--connect", url)
        assert cleared.returncode == 0, cleared.stderr
        gcs("download", str(tmp_path / "none.waypoints"), "--connect", url)
        assert read_plan(tmp_path / "none.waypoints").mission == []
    assert srv.returncode == 0


def test_without_a_vehicle_or_with_a_missing_file():
    assert gcs("upload", "no/such.plan").returncode == 2
    quiet = gcs("download", "x.plan", "--connect", f"udpin:127.0.0.1:{free_udp_port()}", "--timeout", "1")
    assert quiet.returncode == 1 and "no vehicle heartbeat" in quiet.stderr


def test_fly_a_plan_uploads_it_flies_it_in_auto_mission_and_reports_the_items(tmp_path):
    port = free_udp_port()
    out = tmp_path / "flown"
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--param", "RTL_RETURN_ALT=5") as srv:
        run = subprocess.run([sys.executable, "-m", "gcs.cli", "fly", str(SQUARE), "--connect",
                              f"udpin:127.0.0.1:{port}", "--out", str(out)], cwd=ROOT, capture_output=True,
                             text=True, timeout=300)
        deadline = time.monotonic() + 30.0   # fly returns once ON_GROUND; the vehicle disarms COM_DISARM_LAND later
        while "Mission complete: landed, disarmed" not in srv.console() and time.monotonic() < deadline:
            time.sleep(0.1)
        console = srv.console()
    assert run.returncode == 0, run.stderr + console
    rep = json.loads((out / "plan_report.json").read_text())
    assert rep["items_reached"] == rep["items_total"] == 5
    times = [r["reached_s"] for r in rep["items"]]
    assert times == sorted(times)
    for r in rep["items"][1:4]:                      # the square's corners: flown through
        assert r["closest_m"] < 0.15, r
    assert (out / "flight.tlog").stat().st_size > 0
    assert "5 of 5 items reached" in run.stdout and "Mission complete: landed, disarmed" in console


def test_a_plan_keeps_its_planned_home_and_writes_it_back(tmp_path):
    plan = read_plan(SQUARE)
    assert plan.planned_home == Home(*json.loads(SQUARE.read_text())["mission"]["plannedHomePosition"])
    write_plan(tmp_path / "b.plan", plan)
    assert read_plan(tmp_path / "b.plan").planned_home == plan.planned_home


def test_a_moved_plan_has_every_place_at_the_same_offset_from_the_new_home():
    """One plan for several vehicles: each item's local NED about the new home (``place_ned``, the vehicle's own
    map) equals the original's about the planned home; AMSL heights follow the homes' altitude; "here" stays."""
    plan = read_plan(SQUARE)
    home = plan.planned_home
    there = Home(home.lat_deg + 0.0003, home.lon_deg - 0.0004, home.alt_m + 12.0)   # about 33 m N, 30 m W, 12 m up
    amsl = PlanItem(C.MAV_FRAME_GLOBAL_INT, C.MAV_CMD_NAV_WAYPOINT, (0, 0, 0, 0), plan.mission[1].x, plan.mission[1].y,
                    home.alt_m + 5.0)
    here = PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_LAND, (0, 0, 0, 0), 0, 0, 0.0)
    original = Plan(plan.mission + [amsl, here], plan.fence, plan.rally, planned_home=home)
    moved_plan = moved(original, home, there)
    assert moved_plan.planned_home == there
    for a, b in zip(original.mission + original.fence + original.rally,
                    moved_plan.mission + moved_plan.fence + moved_plan.rally, strict=True):
        if a.here or a.frame not in PLACE_FRAMES:
            assert b == a
            continue
        assert (a.x, a.y) != (b.x, b.y)
        assert place_ned(b, there) == pytest.approx(place_ned(a, home), abs=0.01)   # 1 cm: the 1e-7 deg grid
    # and back: the round trip lands on the same integers
    back = moved(moved_plan, there, home)
    for a, b in zip(back.mission, original.mission, strict=True):
        assert abs(a.x - b.x) <= 1 and abs(a.y - b.y) <= 1 and a.z == pytest.approx(b.z, abs=1e-9)

def test_ctrl_c_while_a_plan_flies_lands_disarms_keeps_the_log_and_exits_130(tmp_path):
    # started with SIGINT ignored, as a script's background job is (tilt-gcs takes SIGINT back: gcs/cli.py)
    port, watch_port = free_udp_port(), free_udp_port()
    out = tmp_path / "flown"
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--endpoint", f"udpout:127.0.0.1:{watch_port}",
                "--speed", "10") as srv:
        watcher = Gcs(watch_port)
        try:
            proc = subprocess.Popen([*SIGINT_IGNORED, "-m", "gcs.cli", "fly", str(SQUARE), "--connect",
                                     f"udpin:127.0.0.1:{port}", "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
            watcher.connect()
            watcher.wait("LOCAL_POSITION_NED", lambda m: m.z < -1.0, timeout_s=60.0)   # airborne, flying the plan
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=60)
        finally:
            watcher.close()
        console = srv.console()
    assert proc.returncode == 130 and "aborting: landing" in err and "interrupted" in err, err
    assert "Landing complete" in console and console.index("Landing complete") < console.rindex("] Disarmed"), console
    assert "Mission complete" not in console and not (out / "plan_report.json").exists()
    flight = flightlog.read_tlog(out / "flight.tlog")   # the log: up, then down on the ground
    assert flight.pos_ned_m[:, 2].min() < -1.0 and flight.pos_ned_m[-1, 2] == pytest.approx(0.0, abs=0.05)

