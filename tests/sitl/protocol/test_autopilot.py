"""The MAVLink side without sockets: command acknowledgement, the requests clients make on connect,
telemetry rates, the PARAM protocol and hostile input."""

import math
import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, px4_crc32

from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import BY_NAME, PARAMS, ROW
from tiltsitl.mavlink import wire
from tiltsitl.mavlink.framing import Parser
from tiltsitl.telemetry import messages as telemetry

NAN = math.nan
ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1


def types(msgs):
    return [m.get_type() for m in msgs]


def count(bench, name, seconds):
    bench.read()
    bench.run(seconds)
    return types(bench.read()).count(name)


def test_every_command_is_acked_from_the_autopilot_component_and_unknown_ones_unsupported():
    b = Bench()
    for component in (0, AUTOPILOT):  # MAVProxy's disarm addresses component 0
        ack, _ = b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, component=component)
        assert ack.result == ACCEPTED
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, AUTOPILOT)
        assert (ack.target_system, ack.target_component) == (255, mavlink.MAV_COMP_ID_MISSIONPLANNER)
    ack, _ = b.command(mavlink.MAV_CMD_DO_PARACHUTE)
    assert ack.result == UNSUPPORTED


def test_commands_for_another_component_or_system_are_not_ours():
    b = Bench()
    assert b.send(mavlink.MAVLink_command_long_message(1, 100, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                       1, 0, 0, 0, 0, 0, 0)) == []
    assert b.send(mavlink.MAVLink_command_long_message(7, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                                       1, 0, 0, 0, 0, 0, 0)) == []
    assert not b.vehicle.armed


def test_command_int_is_handled_like_command_long():
    b = Bench()
    replies = b.send(mavlink.MAVLink_command_int_message(1, 1, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0,
                                                         1, 0, 0, 0, 0, 0, 0))
    assert [m.result for m in replies if m.get_type() == "COMMAND_ACK"] == [ACCEPTED]
    assert b.vehicle.armed


def test_arm_with_nan_param1_is_denied_not_an_error():
    b = Bench()
    ack, _ = b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result == mavlink.MAV_RESULT_DENIED and b.autopilot.handler_errors == 0


def test_autopilot_version_by_request_message_and_by_capabilities_request():
    b = Bench()
    for cmd, params in ((mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,)),
                        (mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,))):
        ack, others = b.command(cmd, *params)
        assert ack.result == ACCEPTED
        (version,) = others
        assert version.get_type() == "AUTOPILOT_VERSION"
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        assert version.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET


@pytest.mark.parametrize("cmd, params", [(mavlink.MAV_CMD_REQUEST_MESSAGE, (mavlink.MAVLINK_MSG_ID_HOME_POSITION,)),
                                         (mavlink.MAV_CMD_GET_HOME_POSITION, ())])
def test_home_position_on_request_from_the_configured_home(cmd, params):
    b = Bench(SIM_HOME_LAT=-35.3632621, SIM_HOME_LON=149.1652374, SIM_HOME_ALT=584.0)
    ack, (home,) = b.command(cmd, *params)
    assert ack.result == ACCEPTED and home.get_type() == "HOME_POSITION"
    assert (home.latitude, home.longitude, home.altitude) == (-353632621, 1491652374, 584000)


def test_request_message_of_unknown_message_is_unsupported():
    ack, others = Bench().command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION)
    assert ack.result == UNSUPPORTED and others == []


def test_default_rates_and_set_message_interval():
    b = Bench()
    assert count(b, "LOCAL_POSITION_NED", 1.0) == pytest.approx(telemetry.FAST_RATE_HZ, abs=1)
    assert count(b, "HEARTBEAT", 2.0) == pytest.approx(2, abs=1)
    ack, _ = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100_000)
    assert ack.result == ACCEPTED
    assert count(b, "LOCAL_POSITION_NED", 1.0) == pytest.approx(10, abs=1)
    b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, -1)
    assert count(b, "LOCAL_POSITION_NED", 1.0) == 0
    b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 0)
    assert count(b, "LOCAL_POSITION_NED", 1.0) == pytest.approx(telemetry.FAST_RATE_HZ, abs=1)
    ack, (interval,) = b.command(mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    assert interval.interval_us == round(1e6 / telemetry.FAST_RATE_HZ)
    ack, _ = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION, 1000)
    assert ack.result == UNSUPPORTED


def test_request_data_stream_sets_a_group():
    b = Bench()
    b.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_EXTRA1, 5, 1))
    assert count(b, "ATTITUDE_QUATERNION", 2.0) == pytest.approx(10, abs=1)
    b.send(mavlink.MAVLink_request_data_stream_message(1, 1, mavlink.MAV_DATA_STREAM_ALL, 0, 0))
    assert set(types(b.read()) + types((b.run(1.0), b.read())[1])) <= {"HEARTBEAT"}


def test_status_messages_tell_the_truth():
    b = Bench()
    b.run(1.0)
    msgs = b.read()
    status = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    fence = mavlink.MAV_SYS_STATUS_GEOFENCE
    assert status.onboard_control_sensors_present & fence and status.onboard_control_sensors_health & fence
    landed = [m for m in msgs if m.get_type() == "EXTENDED_SYS_STATE"][-1]
    assert landed.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED == 0 and hb.system_status == mavlink.MAV_STATE_STANDBY
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.run(1.0)
    hb = [m for m in b.read() if m.get_type() == "HEARTBEAT"][-1]
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == mavlink.MAV_STATE_ACTIVE
    times = [m.time_boot_ms for m in b.inbox if m.get_type() == "LOCAL_POSITION_NED"]
    assert times[-1] == pytest.approx(b.fleet.t * 1e3, abs=25)  # time_boot_ms is simulation time


def test_ping_and_timesync_are_answered():
    b = Bench()
    (pong,) = b.send(mavlink.MAVLink_ping_message(123456, 7, 0, 0))
    assert (pong.time_usec, pong.seq, pong.target_system) == (123456, 7, 255)
    assert b.send(mavlink.MAVLink_ping_message(1, 1, 255, 190)) == []  # an answer to someone's ping
    (ts,) = b.send(mavlink.MAVLink_timesync_message(0, 42))
    assert ts.ts1 == 42 and ts.tc1 == pytest.approx(b.fleet.t * 1e9, rel=1e-6)


def test_empty_mission_list():
    (count_msg,) = Bench().send(mavlink.MAVLink_mission_request_list_message(1, 1, mavlink.MAV_MISSION_TYPE_FENCE))
    assert count_msg.count == 0 and count_msg.mission_type == mavlink.MAV_MISSION_TYPE_FENCE


# --- parameters --------------------------------------------------------------------------------------

def param_set(bench, name, value):
    return bench.send(wire.param_set(1, 1, name, value))


def test_param_list_has_every_registry_parameter_with_index_count_and_px4_type():
    hash_check, *values = Bench().send(mavlink.MAVLink_param_request_list_message(1, 1))
    assert (hash_check.param_id, hash_check.param_index) == ("_HASH_CHECK", 0xFFFF)   # first, as PX4; its -1
    assert [v.param_id for v in values] == [p.name for p in PARAMS]
    assert [v.param_index for v in values] == list(range(len(PARAMS)))
    assert {v.param_count for v in values} == {len(PARAMS)}
    assert [v.param_type for v in values] == [mavlink.MAV_PARAM_TYPE_INT32 if p.integer else mavlink.MAV_PARAM_TYPE_REAL32
                                              for p in PARAMS]
    by_name = {v.param_id: v for v in values}
    assert by_name["VEL_KD_X"].param_value == pytest.approx(0.8) and by_name["COM_OF_LOSS_T"].param_value == 1.0
    # an INT32 is its 4 bytes in the float field (PX4: memcpy), not the number converted to a float
    gf_action = struct.pack("<f", by_name["GF_ACTION"].param_value)
    assert struct.unpack("<i", gf_action) == (int(BY_NAME["GF_ACTION"].default),)
    assert struct.unpack("<i", struct.pack("<f", by_name["CAL_ACC0_ID"].param_value)) == (1310988,)


def test_hash_check_is_px4s_crc_of_every_name_and_value_and_follows_a_change():
    b = Bench()
    hash_check, *values = b.send(mavlink.MAVLink_param_request_list_message(1, 1))
    expected = 0
    for v in values:   # over the bytes as they travelled
        expected = px4_crc32(struct.pack("<f", v.param_value), px4_crc32(v.param_id.encode(), expected))
    assert hash_check.param_type == mavlink.MAV_PARAM_TYPE_UINT32
    assert struct.unpack("<I", struct.pack("<f", hash_check.param_value)) == (expected,)
    (read,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"_HASH_CHECK", -1))
    assert struct.pack("<f", read.param_value) == struct.pack("<f", hash_check.param_value)
    param_set(b, "MPC_LAND_SPEED", 0.8)
    (changed,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"_HASH_CHECK", -1))
    assert struct.pack("<f", changed.param_value) != struct.pack("<f", hash_check.param_value)
    assert b.send(mavlink.MAVLink_param_set_message(1, 1, b"_HASH_CHECK", 0.0, mavlink.MAV_PARAM_TYPE_UINT32)) == []


@pytest.mark.parametrize("value", [3, 1, 0])
def test_an_int32_param_set_is_read_bytewise_and_echoed_so(value):
    """MAVSDK's COM_OBL_RC_ACT = 3 arrives as the float 4.2e-45; read bytewise it is 3."""
    b = Bench()
    field = struct.unpack("<f", struct.pack("<i", value))[0]
    replies = b.send(mavlink.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", field, mavlink.MAV_PARAM_TYPE_INT32))
    (v,) = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert v.param_type == mavlink.MAV_PARAM_TYPE_INT32 and struct.pack("<f", v.param_value) == struct.pack("<i", value)
    assert b.store.get("NAV_DLL_ACT") == value


def test_a_param_set_of_the_wrong_type_changes_nothing_and_gets_no_param_value_as_in_px4():
    b = Bench()
    as_float = b.send(mavlink.MAVLink_param_set_message(1, 1, b"NAV_DLL_ACT", 2.0, mavlink.MAV_PARAM_TYPE_REAL32))
    as_int = b.send(mavlink.MAVLink_param_set_message(1, 1, b"MPC_LAND_SPEED", 2.0, mavlink.MAV_PARAM_TYPE_INT32))
    assert "PARAM_VALUE" not in types(as_float + as_int)
    assert b.store.get("NAV_DLL_ACT") == 0 and b.store.get("MPC_LAND_SPEED") == pytest.approx(0.7)
    assert any("NAV_DLL_ACT: type mismatch: sent as REAL32, the parameter is INT32" in t for t in b.texts())
    assert any("MPC_LAND_SPEED: type mismatch: sent as INT32, the parameter is REAL32" in t for t in b.texts())


def test_mpc_xy_p_is_the_horizontal_position_gain():
    b = Bench()
    (v,) = param_set(b, "MPC_XY_P", 1.5)
    assert v.param_value == 1.5
    assert b.fleet.row[0, ROW["POS_K_X"].start] == 1.5 and b.fleet.row[0, ROW["POS_K_Y"].start] == 1.5
    assert b.fleet.row[0, ROW["POS_K_Z"].start] == 2.0
    param_set(b, "POS_K_X", 1.2)
    (read,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"MPC_XY_P", -1))
    assert read.param_value == pytest.approx(1.2)
    assert Bench(MPC_XY_P=0.9).fleet.row[0, ROW["POS_K_Y"].start] == 0.9     # a mission's [params] too


def test_param_read_by_name_and_by_index():
    b = Bench()
    (v,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"ATT_K_Q", -1))
    assert (v.param_id, v.param_value) == ("ATT_K_Q", pytest.approx(3.8))
    (w,) = b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", v.param_index))
    assert w.param_id == "ATT_K_Q"


def test_param_set_writes_the_core_row_and_answers_param_value():
    b = Bench()
    (v,) = param_set(b, "VEL_KP_Z", 12.5)
    assert (v.param_id, v.param_value) == ("VEL_KP_Z", 12.5)
    assert b.fleet.row[0, ROW["VEL_KP_Z"].start] == 12.5
    (d,) = param_set(b, "SIM_GUST_DIR", 90.0)  # user unit degrees, radians in the row
    assert d.param_value == 90.0 and b.fleet.row[0, ROW["SIM_GUST_DIR"].start] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("name, value, why", [
    ("POS_K_X", 99.0, "out of range"),
    ("SIM_PHYS_MULT", 60, "out of range"),   # INT32: a fraction cannot be sent
    ("CTL_RATE_HZ", 50.0, "unstable"),
])
def test_param_set_refusals_keep_the_value_and_say_why(name, value, why):
    b = Bench()
    before = b.store.get(name)
    replies = param_set(b, name, value)
    (v,) = [m for m in replies if m.get_type() == "PARAM_VALUE"]
    assert wire.param_value_of(v) == pytest.approx(before) and b.store.get(name) == before
    assert any(why in t for t in b.texts()), b.texts()


def test_unknown_parameter_is_refused_with_a_hint():
    b = Bench()
    replies = param_set(b, "POS_KX", 1.0)
    assert "PARAM_VALUE" not in types(replies)
    assert any("unknown parameter" in t and "POS_K_X" in t for t in b.texts())
    (error,) = [m for m in replies if m.get_type() == "PARAM_ERROR"]   # PX4's answer (send_error)
    assert (error.param_id, error.error) == ("POS_KX", mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    (read_error,) = [m for m in b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"EKF2_GPS_DELAY", -1))
                     if m.get_type() == "PARAM_ERROR"]   # PX4's internals are not faked
    assert (read_error.param_id, read_error.error) == ("EKF2_GPS_DELAY", mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)
    assert any("unknown parameter 'EKF2_GPS_DELAY'" in t for t in b.texts())
    (index_error,) = [m for m in b.send(mavlink.MAVLink_param_request_read_message(1, 1, b"", len(PARAMS)))
                      if m.get_type() == "PARAM_ERROR"]
    assert (index_error.param_index, index_error.error) == (len(PARAMS), mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST)


def test_a_gain_change_takes_effect_at_the_next_step():
    """v_d = K p_e (eq. 15), echoed in POSITION_TARGET_LOCAL_NED's velocity."""
    b = Bench()
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    b.run(0.5)
    param_set(b, "POS_K_Z", 0.5)
    b.step()
    out = b.fleet.out[0]
    p_e = out[OUT.sp_pos_ned_m + 2] - out[OUT.pos_ned_m + 2]
    assert out[OUT.sp_vel_ned_m_s + 2] == pytest.approx(0.5 * p_e, rel=1e-9)


def test_mav_sys_id_changes_the_source_of_what_is_sent():
    b = Bench()
    (v,) = param_set(b, "MAV_SYS_ID", 3)
    assert v.get_srcSystem() == 3
    b.run(1.0)
    assert {m.get_srcSystem() for m in b.read()} == {3}


def test_hostile_input_is_counted_not_raised():
    b = Bench()
    parser = Parser()
    packet = b._gcs.encode(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3))
    corrupt = packet[:-1] + bytes([packet[-1] ^ 0xFF])
    parser.parse(corrupt + b"\xfd\x09garbage" + bytes(range(256)))
    assert parser.errors >= 1
    # messages that decode but make no sense
    for msg in (mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, NAN, NAN, NAN, 0, 0, 0, 0),
                mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 1e30, -5, 0, 0,
                                                     0, 0, 0),
                mavlink.MAVLink_command_long_message(1, 1, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0, -1e9),
                mavlink.MAVLink_request_data_stream_message(1, 1, 200, 0, 1),
                mavlink.MAVLink_file_transfer_protocol_message(0, 1, 1, [0] * 251),
                mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, 99, 0, *[NAN] * 11)):
        b.send(msg)
    b.run(0.1)
    assert b.autopilot.handler_errors == 0 and not b.vehicle.armed


def test_a_state_no_message_can_carry_is_counted_and_the_rest_still_flows():
    b = Bench()
    b.fleet.x[0, STATE["pos_ned_m"]] = (1e12, 0.0, -1.0)  # latitude far beyond what int32 degE7 holds
    b.run(1.0)
    sent = types(b.read())
    assert b.autopilot.telemetry_errors.get("GLOBAL_POSITION_INT", 0) >= 1
    assert "GLOBAL_POSITION_INT" not in sent and "LOCAL_POSITION_NED" in sent and "HEARTBEAT" in sent
