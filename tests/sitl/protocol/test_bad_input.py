"""Bad input, without sockets: the parser drops and counts each kind of bad packet once, and the vehicle
refuses bad setpoints and commands (naming the field, keeping the last good setpoint, telling the pilot
without flooding). The link health numbers and the throttles alone: test_health, test_throttle."""

import math
import random

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, free_udp_port, offboard_hover, position_target

from bench.hostile import FENCE, frame, harmless, packet, payload_of, refused_commands, refused_setpoints
from tiltsitl.base.layout import SETPOINT, STATE
from tiltsitl.mavlink import checks, modes
from tiltsitl.mavlink import framing as link
from tiltsitl.mavlink.endpoint import MAX_PEERS, UDPIN, Endpoint, EndpointUrl
from tiltsitl.mavlink.framing import Parser
from tiltsitl.sitl.protocol import autopilot, health
from tiltsitl.sitl.protocol.channel import MAX_PEER_PARSERS, Channel

NAN, INF = math.nan, math.inf
ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
HEARTBEAT = mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
GOOD = packet(HEARTBEAT)
ACK = mavlink.MAVLink_command_ack_message(400, 0, 0, 0, 1, 1)   # has extension fields


def flipped(data: bytes, index: int) -> bytes:
    b = bytearray(data)
    b[index] ^= 0x10
    return bytes(b)


BAD = {
    checks.JUNK: b"\x01\x02garbage\x00",
    checks.BAD_CRC: flipped(GOOD, len(GOOD) - 1),
    checks.TRUNCATED: GOOD[:9],
    checks.BAD_LENGTH: frame(ACK.id, payload_of(ACK) + b"\x07\x07", ACK.crc_extra),          # v2, too long
    "bad length (MAVLink 1 short)": frame(ACK.id, payload_of(ACK)[:2], ACK.crc_extra, v1=True),
    "bad length (MAVLink 2 empty)": frame(ACK.id, b"", ACK.crc_extra),
    checks.UNKNOWN_ID: frame(0xABCDE, b"\x01\x02\x03", 0),
    checks.BAD_FLAGS: frame(HEARTBEAT.id, payload_of(HEARTBEAT), HEARTBEAT.crc_extra, incompat=0x02),
}


@pytest.mark.parametrize("kind", list(BAD))
def test_each_kind_of_bad_packet_is_dropped_and_counted_once_between_good_ones(kind):
    p = Parser()
    last = b"" if kind == checks.TRUNCATED else GOOD   # a truncated packet is the datagram's last
    msgs = p.parse(GOOD + BAD[kind] + last)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] * (1 + bool(last))
    assert p.errors == 1 and p.by_kind == {kind.split(" (")[0]: 1} and p.good == len(msgs)


def test_a_stretch_of_garbage_counts_once_and_packets_around_it_survive():
    p = Parser()
    rng = random.Random(3)
    junk = bytes(rng.getrandbits(8) for _ in range(200)).replace(b"\xfd", b"\x00").replace(b"\xfe", b"\x00")
    msgs = p.parse(GOOD + junk + flipped(GOOD, 12) + GOOD)
    assert len(msgs) == 2 and p.errors == 1


def test_a_packet_cut_by_its_datagram_end_does_not_swallow_the_next_datagram():
    p = Parser()
    assert p.parse(GOOD[:7]) == []
    assert [m.get_type() for m in p.parse(GOOD)] == ["HEARTBEAT"]
    assert p.by_kind == {checks.TRUNCATED: 1}


def test_mavlink_1_and_2_mixed_and_trimmed_or_full_payloads_are_good():
    p = Parser()
    v1_full = frame(ACK.id, payload_of(ACK), ACK.crc_extra, v1=True)          # pymavlink's MAVLink 1: extensions too
    v1_base = frame(ACK.id, payload_of(ACK)[:3], ACK.crc_extra, v1=True)      # the C library's: base fields only
    msgs = p.parse(packet(HEARTBEAT, v1=True) + GOOD + v1_full + v1_base + packet(ACK))
    assert [m.get_type() for m in msgs] == ["HEARTBEAT", "HEARTBEAT"] + ["COMMAND_ACK"] * 3
    assert p.errors == 0 and msgs[2].target_system == 1


def test_unknown_ids_are_not_handed_on():
    p = Parser()
    assert p.parse(frame(60000, bytes(20), 0)) == [] and p.by_kind == {checks.UNKNOWN_ID: 1}


def test_an_exception_inside_pymavlink_is_counted_not_raised(monkeypatch):
    p = Parser()

    def boom(data):
        raise RuntimeError("pymavlink bug")
    monkeypatch.setattr(p.mav, "parse_char", boom)
    assert p.parse(GOOD) == [] and p.by_kind == {checks.MALFORMED: 1}
    monkeypatch.undo()
    assert len(p.parse(GOOD)) == 1   # and the parser works on


@pytest.mark.parametrize("msgtype, lengths", [(mavlink.MAVLink_command_ack_message, (3, 10)),
                                              (mavlink.MAVLink_sys_status_message, (31, 43)),
                                              (mavlink.MAVLink_heartbeat_message, (9, 9)),
                                              (mavlink.MAVLink_statustext_message, (51, 54))])
def test_payload_lengths_are_the_mavlink_min_and_max_lengths(msgtype, lengths):
    assert link.payload_lengths(msgtype) == lengths   # MAVLINK_MSG_ID_*_MIN_LEN and _LEN of the C headers


def test_a_channel_keeps_the_counts_of_peers_it_forgets():
    ch = Channel("test", {}, 1)
    for port in range(MAX_PEER_PARSERS + 8):
        ch.parse(GOOD + BAD[checks.BAD_CRC], ("127.0.0.1", port))
    assert ch.decode_errors == MAX_PEER_PARSERS + 8 == ch.good_packets
    assert ch.errors_by_kind == {checks.BAD_CRC: MAX_PEER_PARSERS + 8}


def test_a_flood_from_many_ports_does_not_push_out_a_peer_that_keeps_talking():
    ep = Endpoint(EndpointUrl(UDPIN, "127.0.0.1", free_udp_port()))
    try:
        gcs = ("127.0.0.1", 1)
        for port in range(2, 2 + 3 * MAX_PEERS):
            ep.add_peer(("127.0.0.1", port))
            if port % 4 == 0:
                ep.add_peer(gcs)
        assert gcs in ep.peers and len(ep.peers) == MAX_PEERS
    finally:
        ep.close()


# --- the vehicle: bad setpoints ---------------------------------------------------------------------

REFUSED = refused_setpoints()
NAMED = {"x is NaN": "rejected: x is NaN", "z is inf": "rejected: z is inf", "y is -inf": "rejected: y is -inf",
         "yaw is NaN": "rejected: yaw is NaN", "vx is NaN (velocity mode)": "rejected: vx is NaN",
         "vx absurd": "rejected: vx 500 m/s is beyond", "yaw_rate absurd": "rejected: yaw_rate 1e+06",
         "x beyond the fence": "rejected: x, y 500.0 m from home", "z beyond the fence": "rejected: z 500.0 m above",
         "offset beyond the fence": "rejected: x, y 500.0 m", "x beyond 10 km": "rejected: x 20000 m is beyond",
         "another system": "rejected: target_system 7 is not this vehicle (1)", "q zero": "rejected: q is zero",
         "q not unit": "rejected: q has norm 2, not 1", "q NaN": "rejected: q[0] is NaN",
         "rate NaN": "rejected: body_roll_rate is NaN", "rate absurd": "rejected: body_pitch_rate 10000 rad/s",
         "attitude for another system": "rejected: target_system 7"}


@pytest.fixture(scope="module")
def hovering():
    """One vehicle for many cases: a slower control rate and a long loss timeout make its time cheap."""
    return offboard_hover(0.5, CTL_RATE_HZ=250.0, COM_OF_LOSS_T=60.0, **FENCE)   # setpoints beyond a fence


def hold_stream(b):
    return lambda: b.send(position_target(0.0, 0.0, -1.0))


@pytest.mark.parametrize("what, msg", REFUSED, ids=[w for w, _ in REFUSED])
def test_a_bad_setpoint_is_refused_naming_the_field_and_the_last_good_one_is_kept(hovering, what, msg):
    b = hovering
    b.run(autopilot.SETPOINT_WARN_PERIOD_S)   # past the last case's STATUSTEXT throttle
    good_position, good_attitude = b.vehicle.position_target, b.vehicle.attitude_target
    row = b.vehicle.setpoint_row(b.fleet.t).copy()
    rejected = b.autopilot.rejected_setpoints
    b.read()
    b.send(msg)
    texts = b.texts()
    assert any(msg.get_type() + " " + NAMED[what] in t for t in texts[-1:]), texts[-3:]
    assert b.vehicle.position_target is good_position and b.vehicle.attitude_target is good_attitude
    assert b.autopilot.rejected_setpoints == rejected + 1
    b.run(0.1, each=hold_stream(b))
    np.testing.assert_array_equal(b.vehicle.setpoint_row(b.fleet.t), row)
    assert np.isfinite(b.fleet.x).all() and np.isfinite(row[SETPOINT["pos_ned_m"]]).all()
    assert b.vehicle.mode == modes.OFFBOARD


def test_the_good_target_is_still_tracked_through_a_stream_of_nan_setpoints():
    b = offboard_hover(0.5)
    nan = refused_setpoints()[0][1]

    def stream():
        b.send(position_target(0.5, 0.0, -1.0))
        b.send(nan)
    b.run(8.0, each=stream)
    np.testing.assert_allclose(b.pos_ned_m, (0.5, 0.0, -1.0), atol=0.01)
    texts = [t for t in b.texts() if "rejected: x is NaN" in t]
    assert 1 <= len(texts) <= 8.0 / autopilot.SETPOINT_WARN_PERIOD_S + 1   # throttled, and counted:
    assert "like it)" in texts[-1] and b.autopilot.rejected_setpoints >= 8.0 * 250


def test_only_bad_setpoints_are_no_stream_the_loss_failsafe_holds():
    b = offboard_hover(0.5)
    b.run(2.0, each=lambda: b.send(refused_setpoints()[0][1]))
    assert b.vehicle.mode == modes.HOLD and any("Failsafe" in t for t in b.texts())


def test_setpoints_for_another_component_or_coming_back_from_ourselves_pass_silently():
    b = offboard_hover(0.5)
    target = b.vehicle.position_target
    b.read()
    other_component = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 100, mavlink.MAV_FRAME_LOCAL_NED, 2552, 5, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)
    assert b.send(other_component) == []
    echo = mavlink.MAVLink_set_position_target_local_ned_message(0, 7, 1, 1, 2552, 5, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0)
    (msg,) = Parser().parse(link.Packer(1, 1).encode(echo))
    b.autopilot.handle(msg, b.channel)
    assert b.read() == [] and b.vehicle.position_target is target


# --- the vehicle: bad commands ----------------------------------------------------------------------

def test_commands_with_nan_in_unused_parameters_are_accepted_as_mavsdk_sends_them():
    b = Bench()
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == ACCEPTED     # params 2-7 NaN
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF)[0].result == ACCEPTED                 # all NaN: MIS_TAKEOFF_ALT
    assert b.vehicle.mode == modes.TAKEOFF
    assert b.command(mavlink.MAV_CMD_NAV_LAND)[0].result == ACCEPTED
    assert b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HEARTBEAT, 1e6)[0].result == ACCEPTED
    assert b.autopilot.handler_errors == 0


@pytest.mark.parametrize("what, msg", refused_commands(), ids=[w for w, _ in refused_commands()])
def test_bad_commands_change_nothing(hovering, what, msg):
    b = hovering
    mode, armed, target = b.vehicle.mode, b.vehicle.armed, b.vehicle.position_target.pos_ned_m
    b.read()
    replies = b.send(msg)
    acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
    if msg.target_system == 1:
        assert [a.result for a in acks] in ([DENIED], [mavlink.MAV_RESULT_UNSUPPORTED])
    else:
        assert acks == []      # another system's command: not ours to answer
    b.run(0.2, each=hold_stream(b))
    assert (b.vehicle.mode, b.vehicle.armed, b.vehicle.position_target.pos_ned_m) == (mode, armed, target)


def test_a_flood_of_refused_commands_is_one_statustext_per_second_but_every_command_is_acked():
    b = Bench()
    acks = [b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, INF)[0].result for _ in range(50)]
    assert acks == [DENIED] * 50
    assert [t for t in b.texts() if "Arm/disarm" in t] == ["Arm/disarm: param1 must be 1 or 0, not inf"]
    assert b.autopilot.texts_held == 49
    b.run(autopilot.TEXT_REPEAT_S)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, INF)
    assert len([t for t in b.texts() if "Arm/disarm" in t]) == 2


def test_critical_texts_are_never_held_back():
    b = Bench()
    for _ in range(30):
        b.autopilot.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Failsafe: test")
    assert b.texts().count("Failsafe: test") == 30


def test_a_requested_message_that_cannot_be_packed_is_counted_not_a_handler_error():
    b = Bench()
    b.fleet.x[0, STATE.pos_ned_m] = 1e12          # found by the fuzz: a state GLOBAL_POSITION_INT cannot carry
    b.run(0.1)
    b.read()
    ack, others = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert ack.result == ACCEPTED and "GLOBAL_POSITION_INT" not in [m.get_type() for m in others]
    assert b.autopilot.handler_errors == 0 and b.autopilot.telemetry_errors["GLOBAL_POSITION_INT"] >= 1


def test_sys_status_counts_bad_packets_and_their_recent_share_and_the_console_sums_them_up():
    lines = []
    b = Bench()
    b.autopilot.console = lines.append
    rng = random.Random(1)
    for i in range(200):
        b.channel.parse(GOOD + BAD[rng.choice(list(BAD))] + GOOD, ("127.0.0.1", 9))
        b.step()
    b.run(1.0)
    status = [m for m in b.read() if m.get_type() == "SYS_STATUS"][-1]
    assert status.errors_comm == 200
    assert status.drop_rate_comm == pytest.approx(10000 * 200 / (200 + 400), abs=400)
    b.run(health.SUMMARY_PERIOD_S)
    summaries = [line for line in lines if line.startswith("link: dropped 200 bad packets")]
    assert len(summaries) == 1 and "bad CRC" in summaries[0] and "unknown id" in summaries[0]
    b.run(health.DROP_WINDOW_S + 1.0)
    assert [m for m in b.read() if m.get_type() == "SYS_STATUS"][-1].drop_rate_comm == 0


def test_harmless_fuzz_messages_are_harmless():
    b = offboard_hover(0.5)
    rng = random.Random(2)
    for _ in range(50):
        b.send(harmless(rng))
    assert b.vehicle.mode == modes.OFFBOARD and b.autopilot.rejected_setpoints == 0
