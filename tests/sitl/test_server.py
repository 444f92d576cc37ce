"""The real ``tiltsitl serve`` process on loopback, driven by a pymavlink ground station."""

import argparse
import math
import socket
import subprocess
import sys
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port

from tiltsitl.base.math3d import attitude_error_rad, quat_from_euler
from tiltsitl.base.params import PARAMS
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.wire import HASH_CHECK, HASH_CHECK_INDEX
from tiltsitl.sitl import cli, server

SPEED = "4"                 # the sim runs 4x faster than the wall clock
STREAM_PERIOD_WALL_S = 0.05  # setpoints at 20 Hz wall, as MAVSDK sends them
WAIT_S = 20.0               # the longest any loop below waits for what it expects
ARRIVAL_SLACK_S = 0.3       # how late the first arrival's stamp may be (the receiving process was not scheduled)
PACER_SLACK = 1.01          # the pacer's achieved speed: ahead by no more than its rounding
POSITION_YAW, ATTITUDE_ONLY = 2552, 7
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED


@pytest.fixture
def flight():
    """A server sending to a pymavlink GCS on a free port; yields (server, gcs)."""
    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
            gcs.connect()
            yield srv, gcs
            assert srv.stop() == 0, srv.console()
    finally:
        gcs.close()


class Stream:
    """Call it often: it sends the current setpoints every STREAM_PERIOD_WALL_S."""

    def __init__(self, gcs):
        self.gcs = gcs
        self.position = None   # (x, y, z, yaw)
        self.quat = None
        self._last = 0.0

    def __call__(self):
        if time.monotonic() - self._last < STREAM_PERIOD_WALL_S:
            return
        self._last = time.monotonic()
        mav = self.gcs.mav
        if self.position is not None:
            x, y, z, yaw = self.position
            mav.set_position_target_local_ned_send(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_YAW,
                                                   x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)
        if self.quat is not None:
            mav.set_attitude_target_send(0, 1, 1, ATTITUDE_ONLY, list(self.quat), 0, 0, 0, 0.5)


def arm_and_offboard(gcs, stream):
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=stream).result == ACCEPTED
    stream()
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD, 0,
                      each=stream)
    assert ack.result == ACCEPTED
    gcs.wait("HEARTBEAT", lambda m: m.custom_mode == modes.OFFBOARD, each=stream)


def at(target, tol_m):
    return lambda m: math.dist((m.x, m.y, m.z), target[:3]) < tol_m


def attitude_error_deg(m, q):
    return math.degrees(attitude_error_rad([m.q1, m.q2, m.q3, m.q4], q))


@pytest.mark.slow(13)   # seconds on an idle machine: make test-slow
def test_position_and_attitude_are_tracked_independently_and_a_gain_takes_effect(flight):
    _, gcs = flight
    stream = Stream(gcs)
    stream.position = (2.0, -1.0, -3.0, 0.0)
    q_tilt = quat_from_euler(math.radians(10), math.radians(15), math.radians(30))
    stream.quat = q_tilt
    arm_and_offboard(gcs, stream)
    gcs.wait("LOCAL_POSITION_NED", at(stream.position, 0.02), timeout_s=20, each=stream)
    gcs.wait("ATTITUDE_QUATERNION", lambda m: attitude_error_deg(m, q_tilt) < 0.5, each=stream)
    echo = gcs.wait("POSITION_TARGET_LOCAL_NED", each=stream)
    assert (echo.x, echo.y, echo.z) == pytest.approx((2.0, -1.0, -3.0))
    echo = gcs.wait("ATTITUDE_TARGET", each=stream)
    assert list(echo.q) == pytest.approx(q_tilt, abs=1e-6)

    # move: the position target changes, the attitude target does not; the attitude keeps its target
    stream.position = (0.0, 1.0, -2.0, 0.0)
    worst_deg = 0.0

    def track():
        nonlocal worst_deg
        stream()
        m = gcs.pump()
        if m is not None and m.get_type() == "ATTITUDE_QUATERNION":
            worst_deg = max(worst_deg, attitude_error_deg(m, q_tilt))
    gcs.wait("LOCAL_POSITION_NED", at(stream.position, 0.02), timeout_s=20, each=track)
    assert worst_deg < 1.0

    # parameters: the whole list, then a gain change seen in the position loop (eq. 15: v_d = K p_e)
    gcs.mav.param_request_list_send(1, 1)
    values = {}
    deadline = time.monotonic() + WAIT_S
    while len(values) < len(PARAMS) + 1:   # and the _HASH_CHECK that PX4 sends first
        assert time.monotonic() < deadline, f"{len(values)} of {len(PARAMS)} parameters within {WAIT_S} s"
        v = gcs.wait("PARAM_VALUE", each=stream)
        values[v.param_index] = v
    assert values.pop(HASH_CHECK_INDEX).param_id == HASH_CHECK
    assert [values[i].param_id for i in range(len(PARAMS))] == [p.name for p in PARAMS]
    assert {v.param_count for v in values.values()} == {len(PARAMS)}
    gcs.mav.param_set_send(1, 1, b"POS_K_Z", 0.5, mavlink.MAV_PARAM_TYPE_REAL32)
    v = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "POS_K_Z", each=stream)
    assert v.param_value == 0.5
    stream.position = (0.0, 1.0, -4.0, 0.0)
    echoed = {}
    deadline = time.monotonic() + WAIT_S
    both = []
    while not both:   # a target and a position of one control step (the same time_boot_ms), still far off
        assert time.monotonic() < deadline, f"no POSITION_TARGET_LOCAL_NED and LOCAL_POSITION_NED of one step " \
                                            f"within {WAIT_S} s: {sorted(echoed)[-10:]}"
        m = gcs.wait("POSITION_TARGET_LOCAL_NED", lambda m: abs(m.z - -4.0) < 1e-6, each=stream) \
            if not echoed else gcs.pump(0.05)
        if m is None:
            continue
        if m.get_type() in ("POSITION_TARGET_LOCAL_NED", "LOCAL_POSITION_NED"):
            echoed.setdefault(m.time_boot_ms, {})[m.get_type()] = m
        both = [e for e in echoed.values() if len(e) == 2 and abs(e["LOCAL_POSITION_NED"].z + 4.0) > 0.5]
    target, pos = both[0]["POSITION_TARGET_LOCAL_NED"], both[0]["LOCAL_POSITION_NED"]
    assert target.vz == pytest.approx(0.5 * (target.z - pos.z), rel=1e-4)


def test_offboard_needs_setpoints_and_their_loss_fails_safe_to_hold(flight):
    _, gcs = flight
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD)
    assert ack.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    gcs.wait("STATUSTEXT", lambda m: "Offboard rejected" in m.text)

    stream = Stream(gcs)
    stream.position = (0.0, 0.0, -2.0, 0.0)
    arm_and_offboard(gcs, stream)
    gcs.wait("LOCAL_POSITION_NED", at(stream.position, 0.05), timeout_s=20, each=stream)
    last_sim_ms = gcs.wait("LOCAL_POSITION_NED").time_boot_ms  # the stream stops here
    hb = gcs.wait("HEARTBEAT", lambda m: m.custom_mode == modes.HOLD, timeout_s=5)
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    held = gcs.wait("LOCAL_POSITION_NED")
    assert any("Failsafe" in t for t in gcs.texts)
    assert held.time_boot_ms - last_sim_ms >= 1000  # COM_OF_LOSS_T, simulation time
    assert held.z == pytest.approx(-2.0, abs=0.1)   # holding in the air


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_serve_never_runs_ahead_of_its_speed_and_stops_cleanly_on_sigterm_with_its_log_closed(tmp_path):
    """What holds on any machine: the vehicle's clock never runs ahead of --speed x the wall clock (a loaded
    machine only falls behind; how fast it can go is ``make bench``'s serve_max_speed), it stops on
    SIGTERM with exit code 0 and its summary, and the log holds every message of the vehicle's clock."""
    port = free_udp_port()
    log = tmp_path / "flight.tlog"
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "10", "--log", str(log)) as srv:
            gcs.connect()
            # a light stream that the client reads without falling behind: LOCAL_POSITION_NED every 0.1 sim s
            gcs.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0)
            gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
            stamps = []
            t0 = time.monotonic()
            while time.monotonic() - t0 < 1.5:
                m = gcs.pump(0.1)
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    stamps.append((time.monotonic(), m.time_boot_ms / 1e3))
            assert srv.stop() == 0
        # arrival stamps are late, never early: from the first to the last, at most x10 + one late first stamp
        (w0, s0), (w1, s1) = stamps[0], stamps[-1]
        assert 0.0 < s1 - s0 <= 10.0 * (w1 - w0 + ARRIVAL_SLACK_S)
        assert all(b[1] > a[1] for a, b in zip(stamps, stamps[1:]))   # in order, none twice
        summary = srv.summary()
        assert summary is not None and summary["asked_speed"] == 10.0, srv.console()
        assert 0.0 < summary["achieved_speed"] <= 10.0 * PACER_SLACK     # the server's own clock against the wall
        assert summary["sim_s"] <= 10.0 * summary["wall_s"] + 0.1
    finally:
        gcs.close()
    reader = mavutil.mavlink_connection(str(log))
    seen = {}
    while (m := reader.recv_match()) is not None:
        seen[m.get_type()] = seen.get(m.get_type(), 0) + 1
        assert m.get_srcSystem() == 1
    # the log's rates are the vehicle clock's (50 Hz and 1 Hz of simulation time) over the whole run
    sim_s = summary["sim_s"]
    assert abs(seen["LOCAL_POSITION_NED"] - 50.0 * sim_s) <= 2 and abs(seen["HEARTBEAT"] - sim_s) <= 1.5, seen
    assert {"ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED", "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS",
            "DEBUG_VECT"} <= set(seen)


def test_udpin_endpoint_answers_its_peers_and_survives_garbage():
    port = free_udp_port()
    with Server("--endpoint", f"udpin:127.0.0.1:{port}") as srv:
        link = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            link.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            assert link.recv_match(type="HEARTBEAT", blocking=True, timeout=5) is not None
            good = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mavlink.MAVLink(None, 255, 0))
            for junk in (b"", b"\xfd" * 300, good[:-2] + b"\0\0", good[:5], bytes(range(256)) * 4):
                raw.sendto(junk, ("127.0.0.1", port))
            link.mav.ping_send(123, 9, 0, 0)
            pong = link.recv_match(type="PING", blocking=True, timeout=5)
            assert pong is not None and pong.seq == 9
            status = link.recv_match(type="SYS_STATUS", blocking=True, timeout=5)
            assert status.errors_comm >= 1
        finally:
            link.close()
            raw.close()
        assert srv.stop() == 0


@pytest.mark.parametrize("args, why", [
    (["--endpoint", "tcp:127.0.0.1:5760"], "expected udpin:HOST:PORT"),
    (["--param", "POS_KX=1"], "did you mean POS_K_X"),
    (["--param", "CTL_RATE_HZ=50"], "unstable"),
    (["--speed", "0"], "--speed"),
    (["--home", "47,8"], "LAT,LON,ALT"),
])
def test_bad_arguments_exit_2_saying_why(args, why):
    done = subprocess.run([sys.executable, "-m", "tiltsitl.cli", "serve", *args], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2 and why in done.stderr


def test_one_vehicle_and_a_swarm_of_one_are_the_one_shell_on_px4s_single_vehicle_ports():
    """``serve`` is the shell with one vehicle on PX4 SITL's three ports; ``serve --count 1`` puts that vehicle
    on the same three (PX4's multi-vehicle scheme at instance 0), and vehicle 0 of a swarm is there too."""
    p = argparse.ArgumentParser()
    cli.add_parser(p.add_subparsers())
    single = server.links(cli.configure(p.parse_args(["serve"])))
    px4 = ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540", "udpin:127.0.0.1:14580"]
    assert [(str(url), vehicles) for url, vehicles, _ in single] == [(u, [0]) for u in px4]
    one = server.links(cli.configure(p.parse_args(["serve", "--count", "1"])))
    assert [(str(url), vehicles) for url, vehicles, _ in one] == [(u, [0]) for u in px4]
    three = server.links(cli.configure(p.parse_args(["serve", "--count", "3"])))
    assert [str(url) for url, vehicles, _ in three if 0 in vehicles] == px4
    assert three[0][1] == [0, 1, 2] and all(len(v) == 1 for _, v, _ in three[1:])   # one GCS socket for all


def test_without_endpoints_it_is_px4_sitl():
    p = argparse.ArgumentParser()
    cli.add_parser(p.add_subparsers())
    cfg = cli.configure(p.parse_args(["serve", "--sysid", "3", "--home", "1,2,3"]))
    assert [str(u) for u in cfg.endpoints] == ["udpout:127.0.0.1:14550", "udpout:127.0.0.1:14540",
                                               "udpin:127.0.0.1:14580"]
    assert cfg.params == [{"MAV_SYS_ID": 3, "SIM_HOME_LAT": 1.0, "SIM_HOME_LON": 2.0, "SIM_HOME_ALT": 3.0}]
