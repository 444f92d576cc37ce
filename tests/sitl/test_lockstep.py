"""The lockstep clock's gate (tiltsitl/sitl/lockstep.py) without sockets: who holds the clock, how far the
holder's setpoints let the simulation run, the timeout; and through the vehicle (Bench) the exact setpoint,
PARAM_EXT_SET and the lockstep command of a server without --lockstep. The real server and the real
`tilt-gcs fly --lockstep` over UDP: tests/gcs/test_fly.py."""

import contextlib
import math
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port

from tiltsitl.base.layout import SETPOINT, hold_setpoint
from tiltsitl.mavlink import modes, wire
from tiltsitl.sitl import lockstep
from tiltsitl.sitl.lockstep import Gate, Holder
from tiltsitl.sitl.protocol import streams
from tiltsitl.sitl.protocol.channel import Channel

RATE_HZ = 1000.0
GCS, OTHER = Holder(255, 190, "link"), Holder(245, 190, "link")
ROW = hold_setpoint((1.0, 2.0, -3.0))


def received(msg, who: Holder = GCS):
    """``msg`` as the vehicle receives it from ``who``: packed and parsed again (source ids in the header)."""
    mav = mavlink.MAVLink(None, srcSystem=who.system_id, srcComponent=who.component_id)
    return mavlink.MAVLink(None).decode(bytearray(msg.pack(mav)))


def exact(time_ms: int, who: Holder = GCS, row=ROW):
    return received(wire.exact_setpoint(row, time_ms, 1), who)


LINK, QGC_LINK = Channel("link", streams.DEFAULT_RATE_HZ, 1), Channel("qgc", streams.DEFAULT_RATE_HZ, 1)


def position(time_ms: int, who: Holder = GCS):
    return received(mavlink.MAVLink_set_position_target_local_ned_message(
        time_ms, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0, 1.0, 2.0, -3.0, 0, 0, 0, 0, 0, 0, 0, 0), who)


def heartbeat(gcs: Gcs) -> None:
    """A ground station's HEARTBEAT from ``gcs``: a holder that says it is alive (and names no time)."""
    gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)


@contextlib.contextmanager
def holder_and_watcher(*serve_args: str):
    """A real ``serve --lockstep`` (``serve_args`` more) sending to two ground stations with the same ids
    (255, 190), each its own link: (holder, watcher), both connected; the holder has taken the clock: its
    ACK's time_boot_ms is ``holder.taken_ms``."""
    holder_port, watcher_port = free_udp_port(), free_udp_port()
    with Server("--lockstep", "--endpoint", f"udpout:127.0.0.1:{holder_port}",
                "--endpoint", f"udpout:127.0.0.1:{watcher_port}", *serve_args):
        holder, watcher = Gcs(holder_port), Gcs(watcher_port)
        try:
            holder.connect()
            watcher.connect()
            ack = holder.command(wire.LOCKSTEP_COMMAND, wire.LOCKSTEP_TAKE, 0.0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED
            holder.taken_ms = ack.result_param2
            yield holder, watcher
        finally:
            holder.close()
            watcher.close()


def taken(hold_ms: float = 0.0, t_s: float = 1.0) -> Gate:
    gate = Gate(lambda: 2.0)
    result, _ = gate.request([wire.LOCKSTEP_TAKE, hold_ms], GCS, t_s)
    assert result == mavlink.MAV_RESULT_ACCEPTED
    return gate


def test_a_free_clock_keeps_nothing_and_a_taken_one_waits_for_the_holders_first_answer():
    gate = Gate(lambda: 2.0)
    assert not gate.held and not gate.offer(exact(1000), LINK, 0.0)
    gate = taken()
    assert gate.held and gate.steps(1.0, RATE_HZ, 20) == 0


def test_the_holders_setpoints_wait_for_their_time_and_grant_the_steps_up_to_it():
    gate = taken()
    for t_ms in (1000, 1001, 1005):
        assert gate.offer(exact(t_ms), LINK, 0.0)
    assert gate.steps(1.0, RATE_HZ, 20) == 1                 # the one named 1001 must be handled at its step
    due = gate.due(1.0, RATE_HZ)
    assert [wire.exact_setpoint_of(m)[0] for m, _ in due] == [1000] and due[0][1] is LINK
    assert gate.due(1.0, RATE_HZ) == []                      # taken out
    assert [wire.exact_setpoint_of(m)[0] for m, _ in gate.due(1.001, RATE_HZ)] == [1001]
    assert gate.steps(1.001, RATE_HZ, 20) == 4                # 1001..1004, before the one named 1005
    assert gate.steps(1.001, RATE_HZ, 3) == 3                 # at most what the caller allows
    gate.due(1.005, RATE_HZ)
    assert gate.steps(1.005, RATE_HZ, 20) == 1                # granted through 1005: its own step, no more
    assert gate.steps(1.006, RATE_HZ, 20) == 0


def test_a_time_from_boot_a_little_off_the_millisecond_still_names_its_step():
    gate = taken()
    gate.offer(exact(3217), LINK, 0.0)
    t = sum([1e-3] * 3217)                                    # as the shell accumulates it
    assert t != 3.217 and len(gate.due(t, RATE_HZ)) == 1 and gate.steps(t, RATE_HZ, 20) == 1


def test_the_hold_lets_a_sample_driven_client_answer_every_20_ms():
    gate = taken(hold_ms=20.0)
    gate.offer(position(1000), LINK, 0.0)                    # the answer to the sample of t = 1.000 s
    assert len(gate.due(1.001, RATE_HZ)) == 1                 # that step already ran: in force from the next
    assert gate.steps(1.001, RATE_HZ, 50) == 20               # through 1.020 s, where the next sample is taken
    assert gate.steps(1.021, RATE_HZ, 50) == 0


def test_only_the_holder_moves_the_clock_and_only_one_client_holds_it():
    gate = taken()
    assert not gate.offer(exact(2000, OTHER), LINK, 0.0)     # handled at once, as without lockstep
    assert not gate.offer(exact(2000), QGC_LINK, 0.0)        # QGroundControl's ids (tilt-gcs's too), its own link
    assert gate.steps(1.0, RATE_HZ, 20) == 0
    result, text = gate.request([wire.LOCKSTEP_TAKE, 0.0], OTHER, 1.0)
    assert result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and "held by system 255 component 190" in text
    result, text = gate.request([wire.LOCKSTEP_RELEASE, 0.0], OTHER, 1.0)
    assert result == mavlink.MAV_RESULT_DENIED and gate.holder == GCS
    assert gate.request([wire.LOCKSTEP_TAKE, 0.0], GCS, 1.0)[0] == mavlink.MAV_RESULT_ACCEPTED   # taken again: kept
    assert gate.request([wire.LOCKSTEP_RELEASE, 0.0], GCS, 1.0)[0] == mavlink.MAV_RESULT_ACCEPTED
    assert not gate.held and gate.pop_released() and not gate.pop_released()


def test_bad_requests_are_denied_and_change_nothing():
    gate = Gate(lambda: 2.0)
    for params in ([2.0, 0.0], [1.0, -1.0], [1.0, math.inf], [math.nan, 0.0]):
        result, text = gate.request(params, GCS, 1.0)
        assert result == mavlink.MAV_RESULT_DENIED and "param1 must be 1" in text and not gate.held


def test_a_silent_holder_releases_the_clock_after_the_timeout_on_the_wall_clock():
    gate = taken()
    assert gate.expire(100.0) is None                         # the silence is counted from here
    gate.offer(exact(1000), LINK, 101.0)
    assert gate.expire(102.9) is None
    gate.offer(received(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), LINK, 102.9)   # any packet counts
    assert gate.expire(104.8) is None
    text = gate.expire(105.0)
    assert text == "Lockstep: system 255 component 190 silent for 2.1 s (SIM_LOCKSTEP_TO 2 s): clock released"
    assert not gate.held and gate.pop_released() and gate.due(1.0, RATE_HZ) == []


def test_a_reset_of_the_holder_takes_back_what_was_granted_and_not_run():
    gate = taken()
    for t_ms in (1000, 1100):
        gate.offer(exact(t_ms), LINK, 0.0)
    reset = received(mavlink.MAVLink_command_long_message(1, 1, wire.RESET_POSE_COMMAND, 0, 0, 0, -1, 0, 0, 0, 0))
    assert not gate.offer(reset, LINK, 0.0)                   # the autopilot handles it
    assert gate.steps(1.05, RATE_HZ, 20) == 0 and gate.due(2.0, RATE_HZ) == []


def test_the_exact_setpoint_flies_its_row_bit_for_bit_and_a_float32_one_does_not():
    b = Bench()
    row = hold_setpoint((0.1, 0.2, -1.0 / 3.0), (math.cos(0.1), math.sin(0.1), 0.0, 0.0))
    row[SETPOINT["omega_dot_rad_s2"]] = (0.01, 0.0, 0.0)       # a reference's, no field of SET_ATTITUDE_TARGET
    b.send(wire.exact_setpoint(row, 0, 1))
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, *modes.split(modes.OFFBOARD))
    assert b.vehicle.mode == modes.OFFBOARD
    assert np.array_equal(b.vehicle.setpoint_row(b.fleet.t), row)
    b.send(mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0, *row[:9],
                                                                   0, 0))
    got = b.vehicle.setpoint_row(b.fleet.t)[SETPOINT["pos_ned_m"]]
    assert not np.array_equal(got, row[SETPOINT["pos_ned_m"]])   # float32 on the wire
    np.testing.assert_allclose(got, row[SETPOINT["pos_ned_m"]], atol=1e-7)


def test_a_bad_exact_setpoint_is_refused_naming_the_value_and_the_last_good_one_stays():
    b = Bench()
    b.send(wire.exact_setpoint(ROW, 0, 1))
    bad = ROW.copy()
    bad[SETPOINT["vel_ned_m_s"]][0] = 500.0
    b.send(wire.exact_setpoint(bad, 0, 1))
    assert any("V2_EXTENSION rejected: vel_ned_m_s[0] 500 is beyond the sanity limit 100" in t for t in b.texts())
    assert b.vehicle.position_target.pos_ned_m == (1.0, 2.0, -3.0) and b.vehicle.position_target.vel_ned_m_s[0] == 0


def test_param_ext_set_sets_a_value_unrounded_and_refuses_a_bad_one():
    b = Bench()
    replies = b.send(wire.param_ext_set(1, 1, "VEL_KD_Z", 0.2))
    ack = next(m for m in replies if m.get_type() == "PARAM_EXT_ACK")
    assert ack.param_result == mavlink.PARAM_ACK_ACCEPTED and wire.param_ext_value(ack) == 0.2
    assert b.store.get("VEL_KD_Z") == 0.2 and float(np.float32(0.2)) != 0.2   # a PARAM_SET: float32(0.2)
    assert any(m.get_type() == "PARAM_VALUE" for m in replies)          # what a watching GCS sees
    replies = b.send(wire.param_ext_set(1, 1, "VEL_KD_Z", -5.0))
    ack = next(m for m in replies if m.get_type() == "PARAM_EXT_ACK")
    assert ack.param_result == mavlink.PARAM_ACK_VALUE_UNSUPPORTED and wire.param_ext_value(ack) == 0.2
    assert any(wire.refused_param(t) == "VEL_KD_Z" for t in b.texts()) and b.store.get("VEL_KD_Z") == 0.2


def test_without_lockstep_the_command_is_unsupported_and_says_how_to_get_it():
    b = Bench()
    ack, _ = b.command(wire.LOCKSTEP_COMMAND, wire.LOCKSTEP_TAKE, 0.0)
    assert ack.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert any("start tiltsitl serve with --lockstep" in t for t in b.texts())


def test_logic_steps_end_a_chunk_at_the_step_where_telemetry_is_due():
    assert lockstep.logic_steps(1.0, RATE_HZ, 1.010) == 11    # 1.000 .. 1.010: its OUT row is sent
    assert lockstep.logic_steps(1.0, RATE_HZ, 1.020) == 20    # capped: the next chunk is the step of 1.020
    assert lockstep.logic_steps(1.0, RATE_HZ, 1.0) == 1
    assert lockstep.logic_steps(1.0, RATE_HZ, 0.5) == 1       # overdue: at once
    assert lockstep.logic_steps(1.0, RATE_HZ, 9.0) == 20      # at most a fast-telemetry period
    assert lockstep.logic_steps(1.0, RATE_HZ, math.inf) == 20


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_over_udp_the_clock_waits_for_its_holder_a_watcher_cannot_take_it_and_silence_releases_it():
    with holder_and_watcher("--speed", "5", "--param", "SIM_LOCKSTEP_TO=1") as (holder, watcher):
        t0 = holder.taken_ms
        holder.mav.send(wire.exact_setpoint(ROW, t0 + 300, 1))   # grants the steps up to t0 + 300 ms
        refused = watcher.command(wire.LOCKSTEP_COMMAND, wire.LOCKSTEP_TAKE, 0.0, each=lambda: heartbeat(holder))
        assert refused.result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
        newest = 0
        end = time.monotonic() + 1.0   # the holder alive: held at the steps it granted
        while time.monotonic() < end:
            heartbeat(holder)
            m = watcher.pump(0.02)
            newest = max(newest, getattr(m, "time_boot_ms", 0) if m is not None else 0)
        assert t0 + 250 <= newest <= t0 + 300, (newest, t0)   # the 50 Hz streams' last sample up to t0 + 300
        watcher.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms > t0 + 1300, timeout_s=10.0)   # at --speed
        said = [t for t in watcher.texts if "clock released" in t]
        assert len(said) == 1 and said[0].startswith("Lockstep: system 255 component 190 silent for"), said
        assert said[0].endswith("(SIM_LOCKSTEP_TO 1 s): clock released; running at x5"), said


def test_the_wire_facts_of_lockstep_round_trip_through_pymavlink_bit_for_bit():
    assert wire.LOCKSTEP_COMMAND == 31012 and mavlink.enums["MAV_CMD"][wire.LOCKSTEP_COMMAND].name == "MAV_CMD_USER_3"
    assert wire.EXACT_SETPOINT_TYPE > 32767   # common.xml: V2_EXTENSION message types above 32767 are local experiments
    row = np.array([0.1, -1e-300, 1.0 / 3.0, *range(SETPOINT.size - 3)], dtype=float)
    t_ms, back = wire.exact_setpoint_of(received(wire.exact_setpoint(row, 4_000_000_123, 1)))
    assert t_ms == 4_000_000_123 and np.array_equal(back, row)
    for value in (0.2, 2.0, 0.0, -1e-300, 1.0 + 2.0 ** -52):   # 2.0's bytes start with NULs, pymavlink cuts at them
        assert wire.param_ext_value(received(wire.param_ext_set(1, 1, "VEL_KD_Z", value))) == value


def test_a_take_that_comes_while_the_shell_catches_up_stops_the_clock_at_the_take():
    # At x1000 the loop is always behind the wall clock: the take arrives while it catches up (0.2 s of wall,
    # 200 simulated seconds, a look at the sockets between cycles). From the take on, only the holder's grants
    # move the clock: the rest of that catch-up must not run (it once ran on for up to LAG_LIMIT_WALL_S x speed,
    # so that a lockstep run's set_mode came before its first setpoint was due: "stream setpoints first").
    with holder_and_watcher("--speed", "1000") as (holder, watcher):
        newest, end = 0, time.monotonic() + 1.0   # (at x1000 a second of wall: 1000 s the clock must not run)
        while time.monotonic() < end:
            heartbeat(holder)
            m = watcher.pump(0.02)
            if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                newest = max(newest, m.time_boot_ms)
        assert 0 < newest <= holder.taken_ms, (newest, holder.taken_ms)
