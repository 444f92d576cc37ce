"""Telemetry messages from OUT rows: wire round trips, masks, mappings and physics of the fields."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base import geodesy
from tiltsitl.base import math3d
from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes
from tiltsitl.telemetry import messages as T

G = 9.81
MOTOR_MAX = 1300.0


def random_row(rng: np.random.Generator) -> np.ndarray:
    row = rng.normal(size=OUT.size)
    row[OUT.time_s] = 12.34
    for name in ("quat", "sp_quat"):
        q = rng.normal(size=4)
        row[OUT[name]] = q / np.linalg.norm(q)
    row[OUT["motor_rad_s"]] = rng.uniform(0, MOTOR_MAX, 4)
    row[OUT["tilt_rad"]] = rng.uniform(-math.pi, math.pi, 4)
    return row


@pytest.fixture
def row():
    return random_row(np.random.default_rng(1))


def wire(msg):
    """Pack with pymavlink as a vehicle would, parse the bytes back with a fresh parser."""
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    data = msg.pack(sender)
    parsed = mavlink.MAVLink(None).parse_buffer(data)
    assert len(parsed) == 1
    return parsed[0]


def f32(x):
    return np.asarray(x, dtype=np.float32).astype(float)


def assert_f32(actual, expected):
    np.testing.assert_array_equal(np.asarray(actual, dtype=float), f32(expected))


def test_local_position_ned_round_trip(row):
    m = wire(T.local_position_ned(row, 12340))
    assert m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == 12340
    assert_f32([m.x, m.y, m.z], row[OUT["pos_ned_m"]])
    assert_f32([m.vx, m.vy, m.vz], row[OUT["vel_ned_m_s"]])


def test_attitude_quaternion_and_attitude_round_trip(row):
    m = wire(T.attitude_quaternion(row, 5))
    assert_f32([m.q1, m.q2, m.q3, m.q4], row[OUT["quat"]])
    assert_f32([m.rollspeed, m.pitchspeed, m.yawspeed], row[OUT["omega_frd_rad_s"]])
    a = wire(T.attitude(row, 5))
    q_back = math3d.quat_from_euler(a.roll, a.pitch, a.yaw)
    assert math3d.attitude_error_rad(q_back, row[OUT["quat"]]) < 1e-6
    assert_f32([a.rollspeed, a.pitchspeed, a.yawspeed], row[OUT["omega_frd_rad_s"]])


def test_position_target_round_trip_and_mask(row):
    m = wire(T.position_target_local_ned(row, 7))
    assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED
    assert_f32([m.x, m.y, m.z], row[OUT["sp_pos_ned_m"]])
    assert_f32([m.vx, m.vy, m.vz], row[OUT["sp_vel_ned_m_s"]])
    pos_bits = (mavlink.POSITION_TARGET_TYPEMASK_X_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_Y_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE)
    vel_bits = (mavlink.POSITION_TARGET_TYPEMASK_VX_IGNORE | mavlink.POSITION_TARGET_TYPEMASK_VY_IGNORE
                | mavlink.POSITION_TARGET_TYPEMASK_VZ_IGNORE)
    assert m.type_mask & (pos_bits | vel_bits) == 0
    assert m.type_mask & mavlink.POSITION_TARGET_TYPEMASK_AX_IGNORE  # no acceleration target in OUT

    row[OUT["sp_pos_ned_m"]] = np.nan  # velocity mode
    m = wire(T.position_target_local_ned(row, 7))
    assert m.type_mask & pos_bits == pos_bits and m.type_mask & vel_bits == 0
    assert math.isnan(m.x)


def test_attitude_target_round_trip_and_rate_mode(row):
    m = wire(T.attitude_target(row, 9))
    assert_f32(m.q, row[OUT["sp_quat"]])
    assert_f32([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], row[OUT["sp_omega_frd_rad_s"]])
    assert not m.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert m.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE and m.thrust == 0
    row[OUT["sp_quat"]] = np.nan
    m = wire(T.attitude_target(row, 9))
    assert m.type_mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


def test_actuator_output_status_round_trip(row):
    m = wire(T.actuator_output_status(row, 123456789))
    assert m.time_usec == 123456789 and m.active == 8
    assert_f32(m.actuator[:4], row[OUT["motor_rad_s"]])
    assert_f32(m.actuator[4:8], row[OUT["tilt_rad"]])
    assert list(m.actuator[8:]) == [0.0] * 24


def test_servo_output_raw_pwm_mapping(row):
    row[OUT["motor_rad_s"]] = [0.0, MOTOR_MAX / 2, MOTOR_MAX, 2 * MOTOR_MAX]
    row[OUT["tilt_rad"]] = [0.0, math.pi / 2, -math.pi / 2, math.pi]
    m = wire(T.servo_output_raw(row, 10, MOTOR_MAX))
    assert [m.servo1_raw, m.servo2_raw, m.servo3_raw, m.servo4_raw] == [1000, 1500, 2000, 2000]  # last clipped
    assert [m.servo5_raw, m.servo6_raw, m.servo7_raw, m.servo8_raw] == [1500, 1750, 1250, 2000]
    assert m.servo9_raw == 0


def test_highres_imu_specific_force_rolled_90_degrees(row):
    """At rest rolled 90 deg right, the accelerometer reads gravity along body -y: (0, -g, 0), by hand."""
    row[OUT["acc_ned_m_s2"]] = 0.0
    row[OUT["quat"]] = [math.sqrt(0.5), math.sqrt(0.5), 0.0, 0.0]
    m = wire(T.highres_imu(row, 1, G))
    np.testing.assert_allclose([m.xacc, m.yacc, m.zacc], [0.0, -G, 0.0], atol=1e-5)


def test_highres_imu_specific_force_of_a_hovering_vehicle(row):
    row[OUT["acc_ned_m_s2"]] = 0.0
    row[OUT["quat"]] = [1.0, 0.0, 0.0, 0.0]
    m = wire(T.highres_imu(row, 1, G))
    np.testing.assert_allclose([m.xacc, m.yacc, m.zacc], [0.0, 0.0, -G], atol=1e-6)
    assert_f32([m.xgyro, m.ygyro, m.zgyro], row[OUT["omega_frd_rad_s"]])
    every = (mavlink.HIGHRES_IMU_UPDATED_XACC | mavlink.HIGHRES_IMU_UPDATED_YACC | mavlink.HIGHRES_IMU_UPDATED_ZACC
             | mavlink.HIGHRES_IMU_UPDATED_XGYRO | mavlink.HIGHRES_IMU_UPDATED_YGYRO | mavlink.HIGHRES_IMU_UPDATED_ZGYRO)
    assert m.fields_updated == every


def test_specific_force_of_tilted_hover_and_free_fall():
    q = np.array(math3d.quat_from_euler(math.radians(30), math.radians(-20), math.radians(70)))
    expected = math3d.rotation_matrix(q).T @ np.array([0.0, 0.0, -G])  # math3d.rotation_matrix: eq. (3) as a matrix
    np.testing.assert_allclose(T.specific_force_frd(q, [0.0, 0.0, 0.0], G), expected, atol=1e-12)
    np.testing.assert_allclose(T.specific_force_frd(q, [0.0, 0.0, G], G), 0.0, atol=1e-12)


def test_debug_vects_names_and_values(row):
    msgs = [wire(m) for m in T.debug_vects(row, 42)]
    names = [m.name for m in msgs]
    assert names[:4] == ["ESO_F", "ESO_M", "DIST_F", "DIST_M"]
    assert set(names) == {"ESO_F", "ESO_M", "DIST_F", "DIST_M", "CMD_F", "CMD_M", "LOST_F", "LOST_M",
                          "TDIST_F", "TDIST_M"}
    by_name = {m.name: m for m in msgs}
    for name, column in (("ESO_F", "eso_force_ned_n"), ("DIST_M", "dist_moment_frd_nm"),
                         ("CMD_F", "cmd_force_ned_n"), ("LOST_M", "lost_moment_frd_nm"),
                         ("TDIST_F", "total_dist_force_ned_n"), ("TDIST_M", "total_dist_moment_frd_nm")):
        m = by_name[name]
        assert m.time_usec == 42
        assert_f32([m.x, m.y, m.z], row[OUT[column]])


def test_global_position_int_and_home(row):
    home = geodesy.Home(47.0, 8.0, 500.0)
    row[OUT["pos_ned_m"]] = [0.0, 0.0, -3.0]
    row[OUT["vel_ned_m_s"]] = [1.234, -0.5, 0.25]
    row[OUT["quat"]] = math3d.quat_from_euler(0.0, 0.0, math.radians(-90))
    m = wire(T.global_position_int(row, 100, home))
    assert (m.lat, m.lon, m.alt, m.relative_alt) == (470000000, 80000000, 503000, 3000)
    assert (m.vx, m.vy, m.vz, m.hdg) == (123, -50, 25, 27000)
    h = wire(T.home_position(home, 5))
    assert (h.latitude, h.longitude, h.altitude) == (470000000, 80000000, 500000)
    assert list(h.q) == [1.0, 0.0, 0.0, 0.0]


def test_heartbeat_is_a_px4_quadrotor_with_truthful_flags():
    m = wire(T.heartbeat(True, modes.OFFBOARD, mavlink.MAV_STATE_ACTIVE))
    assert (m.type, m.autopilot) == (mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4)
    assert m.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert m.custom_mode == 393216 and m.system_status == mavlink.MAV_STATE_ACTIVE
    assert mavutil.mode_string_v10(m) == "OFFBOARD"
    disarmed = wire(T.heartbeat(False, modes.HOLD, mavlink.MAV_STATE_STANDBY))
    assert disarmed.base_mode == mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED


def test_streamed_holds_what_the_logs_need_at_50_hz():
    required = {"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED",
                "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS", "DEBUG_VECT"}
    assert required <= set(T.STREAMED)
    assert T.DEFAULT_RATE_HZ["HEARTBEAT"] == 1.0
    assert all(T.DEFAULT_RATE_HZ[name] >= 50.0 for name in required - {"HEARTBEAT"})


def test_each_stream_builds_the_message_it_is_named_for(row):
    """The one table of streams: each name is its class's MAVLink name, and one row makes per_row
    messages of it that pymavlink packs (DEBUG_VECT: one per named vector)."""
    ctx = T.StreamContext(geodesy.Home(), MOTOR_MAX, T.GRAVITY_M_S2, True, modes.OFFBOARD, mavlink.MAV_STATE_ACTIVE)
    for name, spec in T.STREAMS.items():
        msgs = T.stream_messages(name, row, 1234, 1_234_000, ctx)
        assert spec.cls.msgname == name and [m.get_type() for m in msgs] == [name] * spec.per_row
        assert all(wire(m).get_type() == name for m in msgs)
    assert T.STREAMS["DEBUG_VECT"].per_row == len(T.DEBUG_VECTS)
    headless = T.StreamContext(geodesy.Home(), None, T.GRAVITY_M_S2, True, modes.OFFBOARD, mavlink.MAV_STATE_ACTIVE)
    assert [n for n, s in T.STREAMS.items() if not s.available(headless)] == ["SERVO_OUTPUT_RAW", "VFR_HUD"]


def test_one_row_is_required():
    with pytest.raises(ValueError, match="one OUT row"):
        T.local_position_ned(np.zeros((2, OUT.size)), 0)


# --- modes -----------------------------------------------------------------------------------------

def test_mode_numbers_are_px4s():
    assert modes.OFFBOARD == 393216
    assert modes.HOLD == modes.LOITER == 50593792
    assert modes.split(modes.LAND) == (modes.MAIN_AUTO, modes.SUB_AUTO_LAND)


@pytest.mark.parametrize("name", sorted(set(mavutil.px4_map) - {"RATTITUDE", "RTGS", "FOLLOWME"}))
def test_modes_agree_with_pymavlink_px4_map(name):
    """pymavlink's own table of PX4 modes (base_mode, main, sub), as MAVProxy names them."""
    _, main, sub = mavutil.px4_map[name]
    assert modes.parse(name) == modes.custom_mode(main, sub)
    hb = T.heartbeat(True, modes.parse(name), mavlink.MAV_STATE_ACTIVE)
    assert mavutil.mode_string_v10(hb) == name


@pytest.mark.parametrize("spelling, mode", [("offboard", modes.OFFBOARD), ("HOLD", modes.HOLD),
                                            ("Loiter", modes.HOLD), ("AUTO.LOITER", modes.HOLD),
                                            ("takeoff", modes.TAKEOFF), ("LAND", modes.LAND)])
def test_parse_spellings(spelling, mode):
    assert modes.parse(spelling) == mode
    assert modes.parse(modes.name_of(mode)) == mode


def test_unknown_modes():
    with pytest.raises(ValueError, match="unknown flight mode 'HOVER'"):
        modes.parse("HOVER")
    assert modes.name_of(modes.custom_mode(9, 1)) == "CUSTOM(9.1)"
