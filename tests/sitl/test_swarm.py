"""``tiltsitl serve --count N``: N vehicles in one process, PX4's ports, independent autopilots."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from argparse import Namespace
from collections import defaultdict

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import GCS_COMPONENT, GCS_SYSTEM, Gcs, Listener, Server

from tiltsitl.base import geodesy
from tiltsitl.base.exitcodes import EXIT_USAGE
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import ports
from tiltsitl.mavlink.ports import free_port_offset as free_offset
from tiltsitl.sitl import cli, server, world

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


def test_ports_follow_px4():
    assert [ports.offboard_port(i) for i in (0, 1, 9)] == [14540, 14541, 14549]
    assert {ports.offboard_port(i) for i in range(10, 254)} == {14549}       # PX4 past instance 9
    assert [ports.listen_port(i) for i in (0, 9, 253)] == [14580, 14589, 14833]
    assert ports.offboard_port(3, 100) == 14643 and ports.listen_port(3, 100) == 14683


def test_grid_spawn_is_square_and_spaced():
    g = world.grid(10, 3.0)
    assert g.shape == (10, 3) and not g[:, 2].any()
    assert g[:4].tolist() == [[0, 0, 0], [0, 3, 0], [0, 6, 0], [0, 9, 0]]   # 4 columns for 10 vehicles
    assert g[9].tolist() == [6.0, 3.0, 0.0]
    d = np.linalg.norm(g[:, None, :] - g[None, :, :], axis=2) + np.eye(10) * 1e9
    assert d.min() == pytest.approx(3.0)


def args(**kw) -> Namespace:
    base = dict(count=4, endpoint=[], log=None, sysid=None, speed=1.0, port_offset=0, param=[], spawn=None,
                airframe=None, signing_key=None, home=None, ulog=None, log_dir=None)
    return Namespace(**{**base, **kw})


def test_homes_are_the_spawn_points_so_global_positions_share_one_world():
    cfg = cli.configure(args(count=4, spawn="grid:5"))
    lat = np.radians([p["SIM_HOME_LAT"] for p in cfg.params])
    lon = np.radians([p["SIM_HOME_LON"] for p in cfg.params])

    def haversine_m(i, j):   # an independent distance on the sphere
        a = math.sin((lat[j] - lat[i]) / 2) ** 2 + math.cos(lat[i]) * math.cos(lat[j]) * math.sin((lon[j] - lon[i]) / 2) ** 2
        return 2 * geodesy.EARTH_RADIUS_M * math.asin(math.sqrt(a))

    assert haversine_m(0, 1) == pytest.approx(5.0, abs=1e-3)        # east neighbour
    assert haversine_m(0, 2) == pytest.approx(5.0, abs=1e-3)        # north neighbour
    assert haversine_m(0, 3) == pytest.approx(5.0 * math.sqrt(2), abs=1e-3)
    assert lat[2] > lat[0] and lon[1] > lon[0]
    assert [p["MAV_SYS_ID"] for p in cfg.params] == [1, 2, 3, 4]


def test_per_vehicle_parameters():
    cfg = cli.configure(args(count=3, param=["2:SIM_MASS_SCALE=1.2", "COM_OF_LOSS_T=2"]))
    assert [p.get("SIM_MASS_SCALE", 1.0) for p in cfg.params] == [1.0, 1.0, 1.2]
    assert all(p["COM_OF_LOSS_T"] == 2 for p in cfg.params)


@pytest.mark.parametrize("kw, error", [
    (dict(count=0), "--count must be 1..254"),
    (dict(count=255), "--count must be 1..254"),
    (dict(endpoint=["udpin:127.0.0.1:1"]), "not --endpoint"),
    (dict(param=["4:SIM_MASS_SCALE=1"]), "vehicle index must be 0..3"),
    (dict(param=["1:SIM_MAS_SCALE=1"]), "SIM_MAS_SCALE"),
    (dict(spawn="grid:-1"), "positive spacing"),
    (dict(port_offset=60000), "outside 1..65535"),
])
def test_bad_arguments_are_refused(kw, error):
    with pytest.raises(ValueError, match=error):
        cli.configure(args(**kw))


def test_a_spawn_file_with_a_typo_names_the_key(tmp_path):
    f = tmp_path / "spawn.toml"
    f.write_text("[[vehicle]]\nnorth_m = 0\neast_m = 0\n[[vehicle]]\nnorth_m = 4\neast = 1\n")
    with pytest.raises(ValueError, match="east"):
        cli.configure(args(count=2, spawn=str(f)))
    f.write_text("[[vehicle]]\nnorth_m = 0\neast_m = 0\n[[vehicle]]\nnorth_m = 4\neast_m = 1\n")
    assert cli.configure(args(count=2, spawn=str(f))).spawn_ned_m.tolist() == [[0, 0, 0], [4, 1, 0]]
    with pytest.raises(ValueError, match="2 \\[\\[vehicle\\]\\] poses for --count 3"):
        cli.configure(args(count=3, spawn=str(f)))


def test_a_free_port_offset_keeps_every_port_below_the_kernels_ephemeral_range():
    """There an unbound socket's first send (the swarm's own udpout links among them) may take a port
    before the swarm binds it."""
    import random

    low = ports.ephemeral_low()
    with open("/proc/sys/net/ipv4/ip_local_port_range") as f:
        assert low == int(f.read().split()[0])
    rng = random.Random(3)
    for count in (1, 100, 254):
        for _ in range(20):
            off = free_offset(count, rng)
            assert 1000 <= off and ports.listen_port(count - 1, off) < low


def test_lockstep_with_a_swarm_is_refused_before_anything_starts(tmp_path):
    done = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "serve", "--lockstep", "--count", "2",
                           "--log-dir", "logs"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.returncode == EXIT_USAGE and "--lockstep serves one vehicle (not with --count)" in done.stderr
    assert not (tmp_path / "logs").exists()   # nothing made


def test_taken_ports_are_a_clear_error_before_anything_starts():
    off = free_offset(3)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", ports.listen_port(2, off)))
        r = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "serve", "--count", "3", "--port-offset", str(off)],
                           capture_output=True, text=True, timeout=120)
    assert r.returncode == EXIT_USAGE
    assert "cannot open the ports of 3 vehicles" in r.stderr and "in use" in r.stderr
    assert "Ctrl-C" not in r.stdout


@pytest.mark.slow(7)   # seconds on an idle machine: make test-slow
def test_a_swarm_sends_every_vehicle_on_the_gcs_port_and_flies_one_while_the_others_hold():
    n = 5
    off = free_offset(n)
    gcs = Listener(ports.GCS_PORT + off)
    try:
        with Server("--count", str(n), "--port-offset", str(off), "--param", "3:MIS_TAKEOFF_ALT=1.5") as srv:
            by = defaultdict(list)

            def vehicle_s(ms):   # vehicle time spanned by the LOCAL_POSITION_NED received
                lpn = [m.time_boot_ms for m in ms if m.get_type() == "LOCAL_POSITION_NED"]
                return (lpn[-1] - lpn[0]) / 1e3 if len(lpn) > 1 else 0.0

            deadline = time.monotonic() + 60     # however slowly a busy machine runs it
            while (len(by) < n or min(vehicle_s(ms) for ms in by.values()) < 1.5) and time.monotonic() < deadline:
                for m in gcs.collect(0.5):
                    by[m.get_srcSystem()].append(m)
            assert sorted(by) == list(range(1, n + 1))
            for sysid, ms in by.items():
                lpn = [m.time_boot_ms for m in ms if m.get_type() == "LOCAL_POSITION_NED"]
                span_s = (lpn[-1] - lpn[0]) / 1e3
                assert span_s > 1.0 and (len(lpn) - 1) / span_s == pytest.approx(50.0, rel=0.05)  # 50 Hz, vehicle time
                seqs = [m.get_seq() for m in ms]
                assert all((b - a) % 256 == 1 for a, b in zip(seqs, seqs[1:]))             # none lost, own numbering
                gpi = [m for m in ms if m.get_type() == "GLOBAL_POSITION_INT"][-1]
                assert gpi.relative_alt == pytest.approx(0, abs=50)
            # the vehicles stand on a 3 m grid: vehicle 2 (index 1) 3 m east of vehicle 1
            g1 = [m for m in by[1] if m.get_type() == "GLOBAL_POSITION_INT"][-1]
            g2 = [m for m in by[2] if m.get_type() == "GLOBAL_POSITION_INT"][-1]
            east_m = math.radians((g2.lon - g1.lon) / 1e7) * geodesy.EARTH_RADIUS_M * math.cos(math.radians(g1.lat / 1e7))
            assert east_m == pytest.approx(3.0, abs=0.05) and abs(g2.lat - g1.lat) < 5

            # vehicle index 3 (system 4) through its own listening port: arm, take off; the others stay down
            link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.listen_port(3, off)}",
                                              source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
            try:
                acks = {}
                deadline = time.monotonic() + 20
                for cmd in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF):
                    p = [1.0 if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM else math.nan] + [math.nan] * 6
                    link.mav.command_long_send(4, 1, cmd, 0, *p)
                    while cmd not in acks and time.monotonic() < deadline:
                        m = link.recv_match(type="COMMAND_ACK", blocking=True, timeout=0.5)
                        if m is not None:
                            assert m.get_srcSystem() == 4
                            acks[m.command] = m.result
                assert list(acks.values()) == [ACCEPTED, ACCEPTED]
            finally:
                link.close()
            gcs.collect(0.2)  # what was on its way before
            later, deadline = [], time.monotonic() + 60
            while time.monotonic() < deadline and not any(
                    m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 4 and m.relative_alt > 1000
                    for m in later):
                later += gcs.collect(0.5)
            later += gcs.collect(1.0)   # the others' latest, after it climbed
            alt = {s: max((m.relative_alt for m in later if m.get_type() == "GLOBAL_POSITION_INT"
                           and m.get_srcSystem() == s), default=None) for s in range(1, n + 1)}
            assert alt[4] > 1000                       # mm: system 4 climbed towards 1.5 m
            assert all(abs(alt[s]) < 50 for s in (1, 2, 3, 5)), alt
            armed = {m.get_srcSystem(): bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
                     for m in later if m.get_type() == "HEARTBEAT"}
            assert armed == {1: False, 2: False, 3: False, 4: True, 5: False}
            assert srv.stop() == 0
        assert "5 vehicles stopped" in srv.console()
    finally:
        gcs.sock.close()


@pytest.mark.parametrize("action", [0, 1])
def test_a_collision_is_told_by_both_and_stops_them_if_asked(action):
    """In-process swarm of 3 (real sockets on a free range): vehicle 2 put next to vehicle 1 in the
    shared world; both report it once, on every link; with SIM_COL_ACTION 1 both armed ones stop."""
    from tiltsitl import core
    from tiltsitl.base import airframe
    from tiltsitl.base.layout import STATE

    off = free_offset(3)
    gcs = Listener(ports.GCS_PORT + off)
    cfg = cli.configure(args(count=3, port_offset=off, param=[f"SIM_COL_ACTION={action}"]))
    s = server.Shell(cfg, core.Fleet.create(airframe.load(), cfg.params))
    try:
        s._step(1)
        for ap in s.autopilots:
            assert ap.vehicle.arm(ap.time_s, force=True) == ACCEPTED
        s._step(2)
        # vehicle index 1 spawns 3 m east of index 0: move it 2.6 m west (0.4 m apart; radii 0.5 + 0.5)
        s.fleet.x[1, STATE["pos_ned_m"]] = [0.0, -2.6, -0.0]
        world_period = round(server.LOGIC_PERIOD_S * s.rate_hz)   # the shared world is looked at this often
        s._step(world_period)
        s._step(world_period)
        texts = defaultdict(list)
        for m in gcs.collect(0.5):
            if m.get_type() == "STATUSTEXT":
                texts[m.get_srcSystem() - 1].append(m.text)
        assert [t for t in texts[0] if "Collision" in t] == \
            ["Collision with system 2, 0.40 m apart" + ("; motors off" if action else "")]
        assert [t for t in texts[1] if "Collision" in t] == \
            ["Collision with system 1, 0.40 m apart" + ("; motors off" if action else "")]
        assert not [t for t in texts[2] if "Collision" in t]
        assert [ap.vehicle.armed for ap in s.autopilots] == [not action, not action, True]
        assert [s.fleet.row[i, ROW.armed] for i in range(3)] == [float(not action)] * 2 + [1.0]
    finally:
        s.close()
        gcs.sock.close()


@pytest.mark.slow(3)   # seconds on an idle machine: make test-slow
def test_a_client_of_one_vehicle_sees_the_others_as_adsb_traffic_where_they_are():
    n = 3
    off = free_offset(n)
    gcs = Listener(ports.GCS_PORT + off)
    try:
        with Server("--count", str(n), "--port-offset", str(off), "--spawn", "grid:4", "--param", "SIM_ADSB_RATE=2"):
            link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.listen_port(0, off)}",
                                              source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
            try:
                traffic, deadline = {}, time.monotonic() + 20
                while len(traffic) < 2 and time.monotonic() < deadline:
                    link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                    m = link.recv_match(type="ADSB_VEHICLE", blocking=True, timeout=0.5)
                    if m is not None:
                        assert m.get_srcSystem() == 1
                        traffic[m.ICAO_address] = m
            finally:
                link.close()
            own = {}
            for m in gcs.collect(1.0):
                if m.get_type() == "GLOBAL_POSITION_INT":
                    own[m.get_srcSystem()] = m
        assert sorted(traffic) == [2, 3]                        # the others, not itself
        for sysid, a in traffic.items():
            g = own[sysid]                                      # where the vehicle itself says it is
            assert abs(a.lat - g.lat) <= 2 and abs(a.lon - g.lon) <= 2     # degE7: within 2 cm
            assert a.altitude == pytest.approx(g.alt, abs=20)
            assert a.callsign == f"TILT{sysid:03d}" and a.emitter_type == mavlink.ADSB_EMITTER_TYPE_UAV
            assert a.flags & mavlink.ADSB_FLAGS_SIMULATED
        east_m = math.radians((traffic[2].lon - own[1].lon) / 1e7) * geodesy.EARTH_RADIUS_M * math.cos(math.radians(47.4))
        assert east_m == pytest.approx(4.0, abs=0.05)
    finally:
        gcs.sock.close()


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_bad_input_to_one_vehicle_leaves_the_others_untouched():
    """Junk and a refused setpoint sent to vehicle 2's port: vehicle 2 counts them (SYS_STATUS), says so;
    vehicles 1 and 3 count nothing, and all three fly on."""
    n = 3
    off = free_offset(n)
    gcs = Listener(ports.GCS_PORT + off)
    try:
        with Server("--count", str(n), "--port-offset", str(off)) as srv:
            gcs.collect(0.5)
            mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
            nan = float("nan")
            bad_setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
                0, 2, 1, mavlink.MAV_FRAME_LOCAL_NED, 0, nan, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                for k in range(20):
                    s.sendto(bytes([0xFD, 40, 0, 0, k]) + b"\x01" * 30, ("127.0.0.1", ports.listen_port(1, off)))
                    s.sendto(bad_setpoint, ("127.0.0.1", ports.listen_port(1, off)))
            errors, texts, clock = {}, defaultdict(list), defaultdict(list)
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not (errors.get(2, 0) > 0 and len(errors) == n
                                                       and min(len(c) for c in clock.values()) > 100):
                for m in gcs.collect(0.5):
                    kind = m.get_type()
                    if kind == "SYS_STATUS":
                        errors[m.get_srcSystem()] = m.errors_comm
                    elif kind == "STATUSTEXT":
                        texts[m.get_srcSystem()].append(m.text)
                    elif kind == "LOCAL_POSITION_NED":
                        clock[m.get_srcSystem()].append(m.time_boot_ms)
            assert srv.proc.poll() is None
        assert errors[2] > 0 and errors[1] == 0 and errors[3] == 0, errors
        assert any("rejected" in t for t in texts[2])
        assert not any("rejected" in t for t in texts[1] + texts[3])
        assert sorted(clock) == [1, 2, 3] and all(c[-1] > c[0] for c in clock.values())
    finally:
        gcs.sock.close()


def test_a_signed_swarm_signs_every_vehicles_packets(tmp_path):
    """--signing-key with --count: what every vehicle sends on the shared port is signed, and a receiver
    with the key (pymavlink, its own check) takes all of it; one with another key nothing."""
    from tiltsitl.mavlink import signing

    key_file = tmp_path / "key"
    signing.write_key_file(key_file, "swarm-passphrase-1")
    off = free_offset(2)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", ports.GCS_PORT + off))
    sock.settimeout(0.1)
    data = []
    try:
        with Server("--count", "2", "--port-offset", str(off), "--signing-key", str(key_file)):
            deadline = time.monotonic() + 30
            while len(data) < 200 and time.monotonic() < deadline:   # 200 packets: one a datagram
                try:
                    data.append(sock.recv(65536))
                except socket.timeout:
                    pass
    finally:
        sock.close()
    for passphrase, want_all in (("swarm-passphrase-1", True), ("another-passphrase", False)):
        rx = mavlink.MAVLink(None)
        rx.signing.secret_key = signing.passphrase_to_key(passphrase)
        rx.signing.allow_unsigned_callback = lambda *a: False
        taken, refused = defaultdict(int), 0
        for d in data:
            for i in range(len(d)):
                try:
                    m = rx.parse_char(d[i:i + 1])
                except mavlink.MAVError:
                    refused += 1
                    continue
                if m is not None and m.get_type() != "BAD_DATA":
                    taken[m.get_srcSystem()] += 1
        if want_all:
            assert refused == 0 and sorted(taken) == [1, 2] and min(taken.values()) > 20
        else:
            assert not taken and refused > 40


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_one_log_of_every_vehicle_read_back_vehicle_by_vehicle(tmp_path):
    """--log with --count: one .tlog; pymavlink reads every system id from it, and read_tlog(path, k)
    gives vehicle k's flight (vehicle 2 taken off through its port, the others on the ground)."""
    from tiltsitl.analysis.flightlog import read_tlog

    path = tmp_path / "swarm.tlog"
    off = free_offset(3)
    with Server("--count", "3", "--port-offset", str(off), "--log", str(path), "--param", "1:MIS_TAKEOFF_ALT=1") as srv:
        link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ports.listen_port(1, off)}",
                                          source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
        try:
            deadline, done = time.monotonic() + 60, False
            for cmd in (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_NAV_TAKEOFF):
                link.mav.command_long_send(2, 1, cmd, 0, 1.0 if cmd == mavlink.MAV_CMD_COMPONENT_ARM_DISARM else math.nan,
                                           *[math.nan] * 6)
                link.recv_match(type="COMMAND_ACK", blocking=True, timeout=10)
            while not done and time.monotonic() < deadline:
                m = link.recv_match(type="STATUSTEXT", blocking=True, timeout=0.5)
                done = m is not None and "Takeoff complete" in m.text
            assert done
        finally:
            link.close()
        assert "logging every vehicle to" in srv.console()
        assert srv.stop() == 0
    reader = mavutil.mavlink_connection(str(path))
    systems = set()
    while (m := reader.recv_match()) is not None:
        systems.add(m.get_srcSystem())
    assert systems == {1, 2, 3}
    flights = {k: read_tlog(path, system_id=k) for k in (1, 2, 3)}
    assert flights[2].pos_ned_m[:, 2].min() < -0.8            # up towards 1 m (takeoff complete)
    assert np.abs(flights[1].pos_ned_m).max() < 0.01 and np.abs(flights[3].pos_ned_m).max() < 0.01


def test_a_fast_swarm_waits_as_many_times_longer_for_heartbeats_and_mission_packets():
    """At x8 a GCS's once-a-wall-second heartbeats and a mission transfer's retries come 8 simulated
    seconds apart: every vehicle's link failsafe and mission transfer scale their timeouts by 8."""
    from tiltsitl import core
    from tiltsitl.base import airframe

    off = free_offset(2)
    cfg = cli.configure(args(count=2, port_offset=off, speed=8.0))
    s = server.Shell(cfg, core.Fleet.create(airframe.load(), cfg.params))
    try:
        assert [ap.vehicle.failsafes.link_time_scale for ap in s.autopilots] == [8.0, 8.0]
        assert [ap.missions.transfer._time_scale() for ap in s.autopilots] == [8.0, 8.0]
    finally:
        s.close()


def test_each_vehicle_serves_its_own_logs_as_px4_instances_keep_rootfs_n_log(tmp_path):
    """``--log-dir DIR --count N``: vehicle i lists DIR/i (PX4's instance i: rootfs/i/log) and its own
    --ulog file, FILE-<system id>.ulg; LOG_REQUEST_LIST on each vehicle's offboard link over real UDP."""
    assert cli.configure(args(count=1, log_dir=None, ulog=None)).logs[0].log_dir is None
    kept = tmp_path / "logs" / "1" / "2026-01-01" / "10_00_00.ulg"
    kept.parent.mkdir(parents=True)
    kept.write_bytes(bytes(100))
    cfg = cli.configure(args(count=2, log_dir=str(tmp_path / "logs"), ulog=str(tmp_path / "f.ulg")))
    assert [store.log_dir for store in cfg.logs] == [str(tmp_path / "logs" / str(i)) for i in (0, 1)]
    assert [store.files for store in cfg.logs] == [(str(tmp_path / f"f-{k}.ulg"),) for k in (1, 2)]
    assert (tmp_path / "logs" / "0").is_dir()   # made, as PX4's logger makes its log/
    off = free_offset(2)
    links = [Gcs(ports.offboard_port(i, off)) for i in range(2)]
    try:
        with Server("--count", "2", "--port-offset", str(off), "--speed", "4", "--log-dir", str(tmp_path / "logs")):
            sizes = []
            for i, gcs in enumerate(links):
                gcs.wait("HEARTBEAT")
                gcs.link.mav.log_request_list_send(1 + i, mavlink.MAV_COMP_ID_AUTOPILOT1, 0, 0xFFFF)
                entry = gcs.wait("LOG_ENTRY", lambda m: m.get_srcSystem() == 1 + i)
                sizes.append((entry.num_logs, entry.size))
    finally:
        for gcs in links:
            gcs.close()
    assert sizes == [(0, 0), (1, 100)]
