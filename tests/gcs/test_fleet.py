"""``tilt-gcs fly --vehicles`` and ``tilt-gcs report`` of a swarm: the pure parts (vehicle lists, --vary,
the comparison table), then the real ``tiltsitl serve --count 3`` over UDP on 127.0.0.1: bad input
refused with exit 2 before anything arms, three vehicles flying one mission with the mass varied
over them, the report comparing them, and the swarm's own log of all three split by system id."""

import json
import math
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from sitl_support import GCS_COMPONENT, GCS_SYSTEM, SIGINT_IGNORED, Server

from gcs import fleet, plan_flight, report
from tiltsitl.analysis import flightlog
from tiltsitl.analysis import results as analysis
from tiltsitl.analysis.flightlog import FlightData
from tiltsitl.base import airframe
from tiltsitl.base import geodesy
from tiltsitl.base.exitcodes import EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.mavlink.wire import param_value_of, statustext_text
from tiltsitl.reference import mission as mission_mod
from tiltsitl.mavlink import ports
from tiltsitl.telemetry import tlog

pytestmark = pytest.mark.slow(60)  # about 60 s on an idle machine: started early in a parallel run

ROOT = Path(__file__).resolve().parents[2]
MISSION, RUN = "gain_k", "k2"      # a shipped 8 s z step to -3 m from the ground: short, and it hovers at the end
COUNT, SPEED = 3, "4"
MASS = (1.0, 1.15, 1.3)            # --vary SIM_MASS_SCALE=1.0:1.3 over three vehicles
HOVER_TAIL_S = 1.0                 # the last second of the run: hovering at rest at the step's end


# --- pure parts ------------------------------------------------------------------------------------

def test_vehicle_lists_take_ranges_and_lists_in_the_order_given():
    assert fleet.parse_vehicles("1-3,7") == [1, 2, 3, 7]
    assert fleet.parse_vehicles("5, 2-3") == [5, 2, 3]
    assert fleet.parse_vehicles("254") == [254]


@pytest.mark.parametrize("text, error", [
    ("1-3,x", "'x' is not a system id or a range"),
    ("1-", "'1-' is not a system id"),
    ("1..3", "'1..3' is not a system id"),
    ("3-1", "runs backwards"),
    ("0-2", "system ids of a swarm are 1..254"),
    ("250-255", "system ids of a swarm are 1..254"),
    ("1-3,2", "vehicle 2 named twice"),
    ("", "'' is not a system id"),
])
def test_a_bad_vehicle_list_names_the_bad_part(text, error):
    with pytest.raises(fleet.FleetError, match=re.escape(error)):
        fleet.parse_vehicles(text)


def test_vary_spreads_linearly_from_the_first_vehicle_to_the_last():
    values = fleet.vary_values(["SIM_MASS_SCALE=1.0:1.3", "SIM_J_SCALE=2:1"], 4)
    # START + (STOP - START) j / (n - 1), written out
    assert values["SIM_MASS_SCALE"].tolist() == pytest.approx([1.0, 1.1, 1.2, 1.3], abs=1e-15)
    assert values["SIM_J_SCALE"].tolist() == pytest.approx([2.0, 5 / 3, 4 / 3, 1.0], abs=1e-15)
    assert fleet.vehicle_params(values, 2) == {"SIM_MASS_SCALE": pytest.approx(1.2),
                                               "SIM_J_SCALE": pytest.approx(4 / 3)}
    assert fleet.vary_values(["SIM_MASS_SCALE=1.2:1.2"], 1)["SIM_MASS_SCALE"].tolist() == [1.2]


@pytest.mark.parametrize("specs, count, error", [
    (["SIM_MAS_SCALE=1:2"], 3,
     "--vary 'SIM_MAS_SCALE=1:2': unknown parameter 'SIM_MAS_SCALE'; did you mean SIM_MASS_SCALE"),
    (["SIM_MASS_SCALE=1:2:3"], 3, "expected NAME=START:STOP"),
    (["SIM_MASS_SCALE"], 3, "expected NAME=START:STOP"),
    (["SIM_MASS_SCALE=1:x"], 3, "START and STOP must be numbers"),
    (["SIM_MASS_SCALE=1:99"], 3, "99 is out of range [0.2, 5]"),
    (["MAV_SYS_ID=1:3"], 3, "not a parameter of the simulation core"),
    (["SIM_MASS_SCALE=1:2"], 1, "one vehicle takes one value"),
    (["SIM_MASS_SCALE=1:2", "SIM_MASS_SCALE=1:3"], 3, "given twice"),
])
def test_a_bad_vary_is_refused_as_the_sweep_refuses_it(specs, count, error):
    with pytest.raises(fleet.FleetError, match=re.escape(error)):
        fleet.vary_values(specs, count)


def test_each_vehicle_flies_the_mission_with_its_values_over_the_runs_own():
    m = mission_mod.load(mission_mod.resolve("case_c"))
    mine = fleet.vehicle_mission(m, {"SIM_MASS_SCALE": 1.2})
    assert [r.name for r in mine.runs] == [r.name for r in m.runs]
    for theirs, ours in zip(m.runs, mine.runs):
        assert ours.params == {**theirs.params, "SIM_MASS_SCALE": 1.2} and "SIM_MASS_SCALE" not in theirs.params
        assert ours.initial == theirs.initial and ours.trajectory == theirs.trajectory
    assert fleet.vehicle_url(3, 100) == f"udpout:127.0.0.1:{14580 + 2 + 100}"


def _entry(sysid: int, params: dict, offset_m: float) -> report.VehicleEntry:
    t = np.linspace(0.0, 1.0, 11)
    pos = np.zeros((11, 3))
    pos[:, 0] = offset_m
    sp = np.zeros((11, 3))
    q = np.tile(quat_from_euler(0.0, 0.0, 0.0), (11, 1))
    flight = FlightData(time_s=t, pos_ned_m=pos, quat=q, pos_sp_ned_m=sp, quat_sp=q)
    return report.VehicleEntry(sysid, "k2", analysis.Analysis(flight, {"position_rms_m": offset_m}), params)


def test_the_comparison_table_has_a_row_per_vehicle_and_a_column_per_varied_parameter(tmp_path):
    entries = [_entry(k, {"SIM_MASS_SCALE": s, "CTL_TYPE": 0.0}, 0.01 * k) for k, s in zip((1, 2, 3), MASS)]
    assert report.varied_names(entries) == ["SIM_MASS_SCALE"]        # CTL_TYPE is the same for all
    # a parameter one vehicle's log does not show is not compared (nothing says it differs)
    entries[0].params["COM_OF_LOSS_T"] = 1.0
    assert report.varied_names(entries) == ["SIM_MASS_SCALE"]
    entries[1].params["COM_OF_LOSS_T"], entries[2].params["COM_OF_LOSS_T"] = 1.0, 2.0
    assert report.varied_names(entries) == ["COM_OF_LOSS_T", "SIM_MASS_SCALE"]
    del entries[0].params["COM_OF_LOSS_T"], entries[1].params["COM_OF_LOSS_T"], entries[2].params["COM_OF_LOSS_T"]
    table = report.fleet_table(entries, ["SIM_MASS_SCALE"])
    rows = table.split("<tr>")[2:]
    assert len(rows) == 3 and "<th>SIM_MASS_SCALE</th>" in table
    assert rows[1].startswith("<td>2</td><td>k2</td><td>1.15</td><td>0.0200</td>")
    page = report.write_fleet_report(tmp_path, "t", "", entries, plots=True)
    data = json.loads((tmp_path / report.FLEET_JSON).read_text())
    assert [r["SIM_MASS_SCALE"] for r in data["vehicles"]] == list(MASS) and data["varied"] == ["SIM_MASS_SCALE"]
    text = page.read_text()
    for png in ("overlay_position.png", "overlay_attitude_error.png", "metrics_vs_SIM_MASS_SCALE.png"):
        assert (tmp_path / png).stat().st_size > 1000 and f'src="{png}"' in text
    assert text.count("<h2>vehicle ") == 3


# --- the real swarm --------------------------------------------------------------------------------

def gcs(*args: str, timeout_s: float = 300.0) -> tuple[int, str, str]:
    r = subprocess.run([sys.executable, "-m", "gcs.cli", *args], cwd=ROOT, capture_output=True, text=True,
                       timeout=timeout_s)
    return r.returncode, r.stdout, r.stderr


@pytest.fixture(scope="module")
def swarm_server():
    """``tiltsitl serve --count 3`` at x4: (server, port offset)."""
    off = ports.free_port_offset(COUNT)
    with Server("--count", str(COUNT), "--port-offset", str(off), "--speed", SPEED) as srv:
        yield srv, off


@pytest.fixture(scope="module")
def flown(swarm_server, tmp_path_factory):
    """``tilt-gcs fly gain_k --run k2 --vehicles 1-3 --vary SIM_MASS_SCALE=1.0:1.3``: (rc, stdout, stderr, out)."""
    srv, off = swarm_server
    out = tmp_path_factory.mktemp("fleet")
    rc, stdout, err = gcs("fly", MISSION, "--run", RUN, "--vehicles", f"1-{COUNT}", "--vary", "SIM_MASS_SCALE=1.0:1.3",
                          "--port-offset", str(off), "--out", str(out))
    return rc, stdout, err + "\n".join(srv.lines[-30:]), out


def read_param(off: int, sysid: int, name: str, timeout_s: float = 10.0) -> float:
    """PARAM_REQUEST_READ to vehicle ``sysid`` on its listening port (pymavlink, not our link): its value."""
    c = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.listen_port(sysid - 1, off)}",
                                   source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            c.mav.param_request_read_send(sysid, 1, name.encode(), -1)
            m = c.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.5)
            if m is not None and statustext_text(m.param_id) == name and m.get_srcSystem() == sysid:
                return param_value_of(m)
        raise AssertionError(f"vehicle {sysid} did not answer PARAM_REQUEST_READ {name}")
    finally:
        c.close()


def armed_texts(srv, after: int) -> list[str]:
    """The server's console lines since line ``after`` that say a vehicle armed."""
    return [line for line in srv.lines[after:] if "Armed in" in line]


@pytest.mark.parametrize("args, error", [
    (("--vehicles", "2-5"), "no heartbeat within 2 s from vehicles 4 (127.0.0.1:{p4}), 5 (127.0.0.1:{p5})"),
    (("--vehicles", "1-3,x"), "--vehicles '1-3,x': 'x' is not a system id"),
    (("--vehicles", "1-3", "--vary", "SIM_MAS_SCALE=1:1.3"), "unknown parameter 'SIM_MAS_SCALE'"),
    (("--vehicles", "1-3", "--vary", "SIM_MASS_SCALE=1:9"), "9 is out of range [0.2, 5]"),
    (("--vary", "SIM_MASS_SCALE=1:1.3"), "--vary needs --vehicles"),
    (("--vehicles", "1-3", "--signing-key", "no-such.key"), "signing key no-such.key: No such file or directory"),
    (("--vehicles", "1-3", "--run", "k9"), "no run named k9"),
])
def test_bad_input_is_exit_2_before_any_vehicle_arms(swarm_server, tmp_path, args, error):
    srv, off = swarm_server
    before = len(srv.lines)
    rc, _, err = gcs("fly", MISSION, "--run", RUN, "--port-offset", str(off), "--timeout", "2",
                     "--out", str(tmp_path), *args)
    listening = {f"p{k}": ports.listen_port(k - 1, off) for k in (4, 5)}
    assert rc == EXIT_USAGE and error.format(**listening) in err, err
    assert not armed_texts(srv, before), srv.lines[before:]
    assert not any(tmp_path.iterdir())                      # nothing flown, nothing written


def test_a_wrong_port_offset_finds_another_system_and_says_so(swarm_server, tmp_path):
    srv, off = swarm_server
    # vehicle 3's listening port is vehicle 2's at an offset one lower: system 2 answers where 3 was asked
    rc, _, err = gcs("fly", MISSION, "--run", RUN, "--vehicles", "3", "--port-offset", str(off - 1),
                     "--timeout", "5", "--out", str(tmp_path))
    assert rc == EXIT_USAGE
    assert f"127.0.0.1:{ports.listen_port(2, off - 1)} is system 2, not 3" in err, err


def hover_motor_rad_s(run_dir: Path, sysid: int) -> float:
    """Mean rotor speed over the run's last HOVER_TAIL_S (at rest at the step's end), from the vehicle's log."""
    info = json.loads((run_dir / "metrics.json").read_text())["run_info"]
    flight = analysis.mission_flight(flightlog.read_tlog(run_dir / "flight.tlog", system_id=sysid),
                                     info["mission_start_s"], info["duration_s"])
    tail = flight.time_s >= info["duration_s"] - HOVER_TAIL_S
    return float(np.mean(flight.motor_rad_s[tail]))


def test_three_vehicles_fly_the_mission_with_the_mass_varied_and_one_report_compares_them(swarm_server, flown):
    srv, off = swarm_server
    rc, stdout, err, out = flown
    assert rc == EXIT_OK, err
    assert "SIM_MASS_SCALE = 1, 1.15, 1.3" in err
    for k in (1, 2, 3):                                     # progress shown per vehicle
        assert re.search(rf"vehicle +{k}: {RUN}: t = +8\.00 / 8 s", err), err

    # the values as asked, read back from the vehicles themselves (pymavlink, their listening ports)
    assert [read_param(off, k, "SIM_MASS_SCALE") for k in (1, 2, 3)] == pytest.approx(MASS, abs=1e-6)

    data = json.loads((out / report.FLEET_JSON).read_text())
    rows = data["vehicles"]
    assert [r["system_id"] for r in rows] == [1, 2, 3] and data["varied"] == ["SIM_MASS_SCALE"]
    assert [r["SIM_MASS_SCALE"] for r in rows] == pytest.approx(MASS)
    page = (out / "report.html").read_text()
    table = page.split("<table>")[1]
    assert table.count("<tr>") == 1 + COUNT and 'src="metrics_vs_SIM_MASS_SCALE.png"' in page
    assert all(f"vehicle {k}/{RUN}" in stdout for k in (1, 2, 3))
    for k, s in zip((1, 2, 3), MASS):                       # each vehicle's own record, with what it flew with
        m = json.loads((out / f"v{k}" / RUN / "metrics.json").read_text())
        assert m["run_info"]["params"]["SIM_MASS_SCALE"] == pytest.approx(s)

    hover = {k: hover_tail(out / f"v{k}" / RUN, k) for k in (1, 2, 3)}
    # in hover the rotors carry m g and thrust ~ n^2 at unchanged tilts: n scales as sqrt(m)
    af = airframe.load()
    n = [float(np.mean(hover[k].motor_rad_s)) for k in (1, 2, 3)]
    assert [x / n[0] for x in n] == pytest.approx([math.sqrt(s) for s in MASS], rel=1e-3), n
    # ... level, rotors untilted: four of them carry s m0 g, each kf n^2
    assert n == pytest.approx([math.sqrt(s * af.mass_kg * af.gravity_m_s2 / (4 * af.kf_n_s2)) for s in MASS], rel=1e-3)
    # the controller's nominal mass m0 is the first vehicle's: the observer takes up the extra weight
    # (s - 1) m0 g as a downward (NED +z) disturbance force
    eso_z = [float(np.mean(hover[k].eso_force_ned_n[:, 2])) for k in (1, 2, 3)]
    assert eso_z == pytest.approx([(s - 1.0) * af.mass_kg * af.gravity_m_s2 for s in MASS], abs=0.02), eso_z
    # each climbed to the step's 3 m above its own spawn point: the swarm's 3 m grid, kept in the air
    places = {k: global_place(out / f"v{k}" / RUN / "flight.tlog", k) for k in (1, 2, 3)}
    east_m = lambda a, b: math.radians((places[b][1] - places[a][1]) / 1e7) * geodesy.EARTH_RADIUS_M * math.cos(  # noqa: E731
        math.radians(places[a][0] / 1e7))
    north_m = lambda a, b: math.radians((places[b][0] - places[a][0]) / 1e7) * geodesy.EARTH_RADIUS_M  # noqa: E731
    assert east_m(1, 2) == pytest.approx(3.0, abs=0.05) and north_m(1, 2) == pytest.approx(0.0, abs=0.05)
    assert north_m(1, 3) == pytest.approx(3.0, abs=0.05) and east_m(1, 3) == pytest.approx(0.0, abs=0.05)
    assert all(p[2] == pytest.approx(3000, abs=20) for p in places.values()), places


def hover_tail(run_dir: Path, sysid: int) -> FlightData:
    """The run's last HOVER_TAIL_S (at rest at the step's end) from the vehicle's own log."""
    info = json.loads((run_dir / "metrics.json").read_text())["run_info"]
    flight = analysis.mission_flight(flightlog.read_tlog(run_dir / "flight.tlog", system_id=sysid),
                                     info["mission_start_s"], info["duration_s"])
    return analysis.mission_flight(flight, info["duration_s"] - HOVER_TAIL_S)


def global_place(path: Path, sysid: int) -> tuple[float, float, float]:
    """(lat, lon in 1e-7 deg, relative altitude in mm): the median of the vehicle's GLOBAL_POSITION_INT
    while it hovered near 3 m up (above 2.95 m)."""
    up = np.array([(m.lat, m.lon, m.relative_alt) for m in tlog.read_messages(path)
                   if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == sysid and m.relative_alt > 2950])
    return tuple(np.median(up, axis=0))


def test_report_of_a_log_of_three_vehicles_splits_by_system_id_and_sysid_picks_one(flown, tmp_path):
    rc, _, err, out = flown
    assert rc == EXIT_OK, err
    # one log of all three: the vehicles' own logs one after the other (a .tlog is a sequence of records)
    log = tmp_path / "three.tlog"
    log.write_bytes(b"".join((out / f"v{k}" / RUN / "flight.tlog").read_bytes() for k in (1, 2, 3)))
    rc, stdout, err = gcs("report", str(log), "--out", str(tmp_path / "all"), "--no-plots")
    assert rc == EXIT_OK, err
    page = (tmp_path / "all" / "report.html").read_text()
    assert page.count("<h2>vehicle ") == COUNT and "Comparison of 3 vehicles" in page
    data = json.loads((tmp_path / "all" / report.FLEET_JSON).read_text())
    assert [r["system_id"] for r in data["vehicles"]] == [1, 2, 3]
    # the parameters compared are those the log shows (each link fetched its vehicle's list)
    assert data["varied"] == ["SIM_MASS_SCALE"]
    assert [r["SIM_MASS_SCALE"] for r in data["vehicles"]] == pytest.approx(MASS, abs=1e-6)
    split = {k: json.loads((tmp_path / "all" / f"v{k}" / "metrics.json").read_text()) for k in (1, 2, 3)}
    assert all(f"vehicle {k}" in stdout for k in (1, 2, 3))
    rc, _, err = gcs("report", str(log), "--out", str(tmp_path / "two"), "--sysid", "2", "--no-plots")
    assert rc == EXIT_OK, err
    two = json.loads((tmp_path / "two" / "metrics.json").read_text())
    assert not (tmp_path / "two" / report.FLEET_JSON).exists()
    numbers = lambda m: {k: v for k, v in m.items() if isinstance(v, float)}  # noqa: E731
    assert numbers(two) == numbers(split[2]) and numbers(two) != numbers(split[1])
    rc, _, err = gcs("report", str(log), "--out", str(tmp_path / "seven"), "--sysid", "7", "--no-plots")
    assert rc == EXIT_USAGE and "no LOCAL_POSITION_NED from system 7 component 1" in err, err
    rc, _, err = gcs("report", str(log), "--out", str(tmp_path / "gif"), "--animate")
    assert rc == EXIT_USAGE and "holds systems 1, 2, 3; pick one with --sysid" in err


def test_ctrl_c_lands_every_vehicle_and_exits_130(swarm_server, flown, tmp_path):
    srv, off = swarm_server
    # the mission made long (its hover held for 120 s), so that it is surely still flying when interrupted:
    # the progress is printed every 2 s of wall time, 8 s of the vehicles' at x4
    long = tmp_path / f"{MISSION}.toml"
    text = mission_mod.resolve(MISSION).read_text()
    assert "duration_s = 8.0" in text
    long.write_text(text.replace("duration_s = 8.0", "duration_s = 120.0", 1))
    out = tmp_path / "out"
    # started with SIGINT ignored, as a script's background job is (once it then flew on): tilt-gcs takes it back
    proc = subprocess.Popen([*SIGINT_IGNORED, "-m", "gcs.cli", "fly", str(long), "--run", RUN, "--vehicles",
                             f"1-{COUNT}", "--port-offset", str(off), "--out", str(out), "--no-plots"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen: list[str] = []
    reader = threading.Thread(target=lambda: seen.extend(iter(lambda: proc.stderr.read(1), "")), daemon=True)
    reader.start()
    airborne = [re.compile(rf"vehicle +{k}: {RUN}: t = +[1-9][0-9]*\.[0-9]+ / 120 s") for k in (1, 2, 3)]
    deadline = time.monotonic() + 120
    while not all(p.search("".join(seen)) for p in airborne):
        assert proc.poll() is None and time.monotonic() < deadline, "".join(seen)
        time.sleep(0.05)
    before = len(srv.lines)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(60) == EXIT_INTERRUPTED, "".join(seen)
    reader.join(10)
    assert "interrupted" in "".join(seen)
    after = srv.lines[before:]   # each vehicle down (its touchdown), then disarmed (by tilt-gcs once ON_GROUND)
    for k in (1, 2, 3):
        said = [i for i, line in enumerate(after) if f"vehicle {k}: " in line]
        down = [i for i in said if "Landing complete" in after[i]]
        disarmed = [i for i in said if "Disarmed" in after[i] or "disarmed" in after[i]]
        assert down and disarmed and down[0] <= disarmed[-1], after
    for k in (1, 2, 3):                                     # each vehicle's log kept, readable, up to the landing
        f = flightlog.read_tlog(out / f"v{k}" / RUN / "flight.tlog", system_id=k)
        assert f.pos_ned_m[:, 2].min() < -0.5 and f.pos_ned_m[-1, 2] == pytest.approx(0.0, abs=0.01)


# --- a QGroundControl plan on every vehicle, signed -------------------------------------------------

SQUARE = ROOT / "tests" / "data" / "square.plan"
PASSPHRASE = "fleet-plan-passphrase"
SHORT_FENCE_M = 3.0   # vehicle 2's GF_MAX_HOR_DIST: the square's waypoints lie 5 m from home, beyond it


@pytest.fixture(scope="module")
def signed_plan_flight(tmp_path_factory):
    """``serve --count 3 --signing-key`` (vehicle 2 with a 3 m geofence) and ``tilt-gcs fly square.plan
    --vehicles 1-3 --signing-key``: (rc, stdout, stderr, out, server console)."""
    from tiltsitl.mavlink import signing

    d = tmp_path_factory.mktemp("signed")
    key = d / "key.txt"
    signing.write_key_file(key, PASSPHRASE)
    off = ports.free_port_offset(COUNT)
    with Server("--count", str(COUNT), "--port-offset", str(off), "--speed", SPEED, "--signing-key", str(key),
                "--param", f"1:GF_MAX_HOR_DIST={SHORT_FENCE_M:g}", "--param", "RTL_RETURN_ALT=4") as srv:
        rc, stdout, err = gcs("fly", str(SQUARE), "--vehicles", f"1-{COUNT}", "--port-offset", str(off),
                              "--signing-key", str(key), "--out", str(d / "out"))
    return rc, stdout, err, d / "out", srv.console()


def test_a_plan_flies_on_each_vehicle_about_its_own_home_signed_and_a_refusal_names_the_vehicle(signed_plan_flight):
    rc, stdout, err, out, console = signed_plan_flight
    assert rc == EXIT_USAGE, err                                   # one vehicle refused: a usage error ...
    summary = json.loads((out / fleet.PLAN_SUMMARY).read_text())
    assert "vehicle 2: the vehicle refused the mission upload: MAV_MISSION_INVALID_PARAM5_X" in err, err
    assert f"beyond GF_MAX_HOR_DIST {SHORT_FENCE_M:g} m" in summary["2"]["error"]
    plan = fleet.read_plan(SQUARE)
    expected = [None if (p := plan_flight.item_place(it, plan.planned_home)) is None else pytest.approx(p, abs=0.01)
                for it in plan.mission]
    for k in (1, 3):                                               # ... while the others flew the whole plan
        assert summary[str(k)] == {"items_reached": len(plan.mission), "items_total": len(plan.mission)}
        assert f"vehicle   {k}: {len(plan.mission)} of {len(plan.mission)} items reached" in stdout
        rep = json.loads((out / f"v{k}" / "plan_report.json").read_text())
        # each vehicle's places about its own home (its HOME_POSITION) are the plan's about its planned home
        assert [r["place_ned_m"] for r in rep["items"]] == expected
        assert all(r["closest_m"] < 0.3 for r in rep["items"] if r["closest_m"] is not None), rep
    assert "Signing: dropped" not in console                       # every packet of the GCS was signed right
