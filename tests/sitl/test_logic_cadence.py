"""A vehicle's Python logic runs when its next telemetry message is due, not every control period:
at the default rates every 20 ms of simulated time (50 Hz), every period for a link that asked for a
message every period; in one server and in each vehicle of a swarm alike."""

from __future__ import annotations

import socket
from argparse import Namespace

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.mavlink.endpoint import parse_url
from tiltsitl.mavlink import ports
from tiltsitl.sitl import cli, server

STEPS = 1000          # one simulated second at 1 kHz


def counted(ap) -> list[float]:
    """Count ``ap.after_step`` calls (the times, from the OUT row's clock) without changing what it does."""
    times, inner = [], ap.after_step

    def after_step():
        times.append(round(ap.fleet.t, 6))
        inner()
    ap.after_step = after_step
    return times


def test_one_server_runs_its_logic_at_the_telemetry_rate_and_every_period_for_a_1_khz_stream():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        fleet = core.Fleet.create(airframe.load(), [{}])
        shell = server.Shell(server.ServeConfig([{}], (parse_url(f"udpout:127.0.0.1:{sink.getsockname()[1]}"),)),
                             fleet)
        try:
            times = counted(shell.autopilot)
            for _ in range(STEPS):
                shell._step(1)
            assert len(times) == STEPS // 20                     # 50 Hz of simulated time
            assert {round(b - a, 6) for a, b in zip(times, times[1:])} == {0.02}
            shell.ports[0].parser.schedule.set_interval("POSITION_TARGET_LOCAL_NED", 1e-3, fleet.t - 1e-3)
            times.clear()
            for _ in range(100):
                shell._step(1)
            assert len(times) == 100                              # every period while a link asks for it
        finally:
            shell.close()


def test_in_a_swarm_only_the_vehicle_asked_for_a_1_khz_stream_runs_its_logic_every_period():
    off = ports.free_port_offset(3)
    cfg = cli.configure(Namespace(count=3, endpoint=[], log=None, sysid=None, speed=1.0, port_offset=off, param=[],
                                    spawn=None, airframe=None, signing_key=None, home=None))
    s = server.Shell(cfg, core.Fleet.create(airframe.load(), cfg.params))
    try:
        s._step(1)
        times = [counted(ap) for ap in s.autopilots]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:    # to vehicle index 1's listening port
            gcs.settimeout(10.0)
            mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
            gcs.sendto(mavlink.MAVLink_command_long_message(
                2, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                1000, 0, 0, 0, 0, 0).pack(mav), ("127.0.0.1", ports.listen_port(1, off)))
            s._receive(10.0)
            reader = mavlink.MAVLink(None)
            ack = [m for m in reader.parse_buffer(gcs.recv(65536)) or [] if m.get_type() == "COMMAND_ACK"]
        assert ack and ack[0].result == mavlink.MAV_RESULT_ACCEPTED and ack[0].get_srcSystem() == 2
        s._step(STEPS)
        # the others, at rest with nobody at their links, look once a second (streams.REST_PERIOD_S)
        assert [len(t) for t in times] == [1, STEPS, 1]
    finally:
        s.close()


def make_swarm(count: int, speed: float) -> server.Shell:
    cfg = cli.configure(Namespace(count=count, endpoint=[], log=None, sysid=None, speed=speed,
                                    port_offset=ports.free_port_offset(count), param=[], spawn=None, airframe=None,
                                    signing_key=None, home=None))
    return server.Shell(cfg, core.Fleet.create(airframe.load(), cfg.params))


@pytest.mark.parametrize("speed, steps", [(1, 1), (5, 1), (9.9, 1), (10, 2), (50, 10), (100, 20), (400, 20)])
def test_a_swarm_looks_at_its_sockets_every_control_period_below_x10(speed, steps):
    """Between two looks at the sockets a swarm advances one control period up to x10 (a setpoint is
    used within 2 of its arrival), those of 0.2 ms of wall time above, never beyond one 50 Hz telemetry
    period; with no vehicle asking for more than the default rates."""
    s = make_swarm(2, speed)
    try:
        assert s.cycle_steps == steps
        s._step(1)
        advanced = []
        for _ in range(200):
            t0 = s.fleet.t
            advanced.append((s._cycle(s.cycle_steps), round((s.fleet.t - t0) * s.rate_hz, 9)))
        assert {n for n, _ in advanced} == {steps} and all(n == dt for n, dt in advanced)
    finally:
        s.close()


def test_a_swarm_behind_the_wall_clock_catches_up_in_one_cycle_but_not_past_the_logic():
    """Asked for the periods it is behind, a cycle holds them in one call of the core, up to the first
    vehicle whose logic is due: the logic still runs at its own instants (every 50 Hz period here: armed)."""
    s = make_swarm(2, 1.0)
    try:
        s._step(1)
        for ap in s.autopilots:
            ap.vehicle.arm(s.fleet.t, force=True)
        s._next_logic[:] = s.fleet.t   # as a packet that arms it would (Swarm._receive)
        period = round(s.rate_hz * server.LOGIC_PERIOD_S)
        held = []
        for _ in range(60):
            t0 = s.fleet.t
            n = s._cycle(7)
            assert round((s.fleet.t - t0) * s.rate_hz, 9) == n
            held.append(n)
            t_out = s.fleet.t - 1.0 / s.rate_hz
            assert s._next_logic.min() > t_out + server.TIME_EPS_S   # every logic due was run
        assert max(held) == 7 and min(held) >= 1
        boundaries = np.cumsum([1] + held)   # the steps after which a cycle ended
        # every period, in one phase: the telemetry's grid, or the logic floor's from the arming when
        # nobody listens (a link refused at once: one packet per datagram tells it within the first send)
        last = int(boundaries[-1]) // period - 1
        assert any(all((phase + k * period) in boundaries for k in range(1, last)) for phase in range(period))
    finally:
        s.close()


def test_a_vehicle_at_rest_runs_its_logic_only_for_its_telemetry_and_once_after_a_packet():
    """Every link at 5 Hz: vehicle 1 (disarmed on the ground) runs its logic 5 times a simulated second,
    vehicle 2 (armed, on the ground: its land detector and COM_DISARM_PRFLT timer run) 50 times; a
    packet to vehicle 1 is seen at the next 50 Hz instant; armed over the wire it keeps the 50 Hz floor,
    and its preflight timer disarms it on time (to the floor's 20 ms)."""
    off = ports.free_port_offset(2)
    cfg = cli.configure(Namespace(count=2, endpoint=[], log=None, sysid=None, speed=1.0, port_offset=off,
                                    param=["COM_DISARM_PRFLT=1.5"], spawn=None, airframe=None, signing_key=None,
                                    home=None))
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)    # a ground station on 14550: the one link
    listener.bind(("127.0.0.1", ports.GCS_PORT + off))            # someone listens to
    s = server.Shell(cfg, core.Fleet.create(airframe.load(), cfg.params))
    try:
        s._step(1)
        t = s.fleet.t
        for ap in s.autopilots:
            for ch in ap.channels:
                for name, interval in ch.schedule.interval_s.items():
                    if interval is not None:
                        ch.schedule.set_interval(name, 0.2, t)
        assert s.autopilots[1].vehicle.arm(t, force=True) == mavlink.MAV_RESULT_ACCEPTED
        s._next_logic[:] = t
        times = [counted(ap) for ap in s.autopilots]
        s._step(STEPS)
        assert [len(x) for x in times] == [5, STEPS // 20]
        assert s.autopilots[0].at_rest and not s.autopilots[1].at_rest
        assert {round(b - a, 6) for a, b in zip(times[0], times[0][1:])} == {0.2}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gcs:
            mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
            ping = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                        mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
            gcs.sendto(ping.pack(mav), ("127.0.0.1", ports.listen_port(0, off)))
            s._receive(10.0)
            arrived = s.fleet.t
            times[0].clear()
            s._step(20)
            assert len(times[0]) == 1 and times[0][0] - arrived <= 0.02 + 1e-9   # seen at the next floor instant
            s._step(STEPS // 2)
            assert len(times[0]) <= 1 + 3                                        # then at rest: 5 Hz again
            arm = mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                       1, 0, 0, 0, 0, 0, 0)
            gcs.sendto(arm.pack(mav), ("127.0.0.1", ports.listen_port(0, off)))
            s._receive(10.0)
        armed_at = s.fleet.t
        assert s.autopilots[0].vehicle.armed
        times[0].clear()
        s._step(2 * STEPS)
        v = s.autopilots[0].vehicle
        assert not v.armed                                     # COM_DISARM_PRFLT: no takeoff within 1.5 s
        runs = times[0]
        gaps = np.diff(runs)
        last_armed = int(np.argmax(gaps > 0.02 + 1e-6))       # the floor while armed, then at rest again
        assert (gaps[:last_armed] <= 0.02 + 1e-6).all() and last_armed >= 1.5 * 50 - 2
        assert 1.5 <= runs[last_armed] - armed_at <= 1.5 + 0.05     # disarmed to the floor's 20 ms
        assert (gaps[last_armed:] >= 0.1).all()
    finally:
        s.close()
        listener.close()


def test_a_link_nobody_listens_to_does_not_wake_the_logic():
    """The one listener asks for 5 Hz of everything: the logic runs at the 50 Hz floor, never at the
    default 50 Hz rates of the links where nobody is (their schedules wait)."""
    s = make_swarm(1, 1.0)
    try:
        ap = s.autopilots[0]
        s._step(1)
        gcs_channel = s.ports[0].channels[0]   # the GCS port's (the first)
        for ch in ap.channels:
            ch.active = ch is gcs_channel
        t = s.fleet.t
        for name, interval in gcs_channel.schedule.interval_s.items():
            if interval is not None:
                gcs_channel.schedule.set_interval(name, 0.2, t)
        gcs_channel.schedule.due(t)   # each sent once now
        # the next message the listener gets is 0.2 s away: the logic floor (20 ms) comes first
        assert ap.next_due_s() > t + 0.1
        assert ap.at_rest and ap.next_logic_s(t) == pytest.approx(ap.next_due_s())   # disarmed on the ground
        assert ap.next_logic_s(t, woken=True) == pytest.approx(t + server.LOGIC_PERIOD_S)
        ap.vehicle.arm(t, force=True)
        assert ap.next_logic_s(t) == pytest.approx(t + server.LOGIC_PERIOD_S)
        for ch in ap.channels:
            ch.active = True          # someone came to every link: their waiting schedules are due at once
        assert ap.next_due_s() <= t + 1e-9
    finally:
        s.close()


def test_a_collision_radius_set_at_run_time_is_used_at_the_next_look_at_the_world():
    """Two vehicles 1.5 m apart, SIM_COL_RADIUS 0.5 m each: no contact; vehicle 1's radius set to 1.2 m
    (PARAM_SET's path, ParamStore.set): the next look at the shared world reports the contact to both."""
    off = ports.free_port_offset(2)
    cfg = cli.configure(Namespace(count=2, endpoint=[], log=None, sysid=None, speed=1.0, port_offset=off, param=[],
                                    spawn="grid:1.5", airframe=None, signing_key=None, home=None))
    s = server.Shell(cfg, core.Fleet.create(airframe.load(), cfg.params))
    texts = []
    try:
        for ap in s.autopilots:
            ap.console = texts.append
        s._step(100)
        assert not any("Collision" in t for t in texts)
        s.autopilots[0].params.set("SIM_COL_RADIUS", 1.2)
        s._step(100)
        assert sum("Collision with system" in t for t in texts) == 2
    finally:
        s.close()


def console_time(line: str) -> float:
    """The vehicle time of a console line ('[    12.345] text')."""
    return float(line.split("]", 1)[0].strip("[ "))


@pytest.mark.slow(8)   # seconds on an idle machine: make test-slow
def test_a_resting_vehicles_timed_text_leaves_on_time_with_slow_telemetry():
    """The real server, disarmed on the ground, every stream asked at 1 Hz (so its logic need run only once a
    second for its telemetry): a GPS turned off (SIM_SENS_PRESET 2) is said lost after EKF2's no-aiding time to
    the logic period (20 ms) on the vehicle's own clock, not at the next telemetry message (up to 1 s late)."""
    from sitl_support import Gcs, Server, free_udp_port

    from tiltsitl.sitl.flight.failures import NOAID_TIMEOUT_S
    from tiltsitl.sitl.protocol import streams
    from tiltsitl.sitl.protocol.streams import LOGIC_PERIOD_S

    SLOW_INTERVAL_US = 1e6

    port = free_udp_port()
    gcs = Gcs(port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--param", "SIM_SENS_PRESET=2",
                    "--param", "SYS_FAILURE_EN=1") as srv:
            gcs.connect()
            for msg_id in streams.ID_OF.values():   # every stream at most once a second (as a slow radio asks)
                rate = gcs.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, SLOW_INTERVAL_US)
                assert rate.result == mavlink.MAV_RESULT_ACCEPTED
            ack = gcs.command(mavlink.MAV_CMD_INJECT_FAILURE, mavlink.FAILURE_UNIT_SENSOR_GPS,
                              mavlink.FAILURE_TYPE_OFF, 0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            gcs.wait("STATUSTEXT", lambda m: "Local position lost" in gcs.texts[-1], timeout_s=NOAID_TIMEOUT_S + 10)
            assert srv.stop() == 0
        lines = srv.lines
        injected = console_time(next(line for line in lines if "Failure injected: GPS" in line))
        lost = console_time(next(line for line in lines if "Local position lost" in line))
        # the fix's timer starts at the first logic pass after the command (woken: one period at most)
        assert NOAID_TIMEOUT_S <= lost - injected <= NOAID_TIMEOUT_S + 2 * LOGIC_PERIOD_S + 1e-6, (injected, lost)
    finally:
        gcs.close()
