"""Decoding offboard setpoints: every type_mask MAVSDK sends, and the fully actuated rule."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import (
    ATT_MODE_ATTITUDE,
    ATT_MODE_RATES,
    POS_MODE_ACCELERATION,
    POS_MODE_POSITION,
    POS_MODE_VELOCITY,
    SETPOINT,
)
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.sitl.flight import setpoints
from tiltsitl.sitl.flight.setpoints import SetpointError

NAN = math.nan
HERE = (10.0, 20.0, -3.0)  # the vehicle's position when the message arrives


def position_msg(type_mask, frame=mavlink.MAV_FRAME_LOCAL_NED, pos=(1.0, 2.0, -3.0), vel=(0.1, 0.2, 0.3),
                 acc=(0.01, 0.02, 0.03), yaw=0.5, yaw_rate=0.25):
    return mavlink.MAVLink_set_position_target_local_ned_message(0, 1, 1, frame, type_mask, *pos, *vel, *acc,
                                                                 yaw, yaw_rate)


def attitude_msg(type_mask, q=(1.0, 0.0, 0.0, 0.0), rates=(0.1, 0.2, 0.3), thrust=0.5):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, type_mask, list(q), *rates, thrust)


def decode(msg, heading_rad=0.0, yaw_now_rad=-1.0):
    return setpoints.decode_position_target(msg, 7.0, HERE, heading_rad, yaw_now_rad)


def test_set_position_ned_2552_is_position_and_yaw():
    t = decode(position_msg(2552))
    assert t.pos_mode == POS_MODE_POSITION
    assert t.pos_ned_m == (1.0, 2.0, -3.0)
    assert t.vel_ned_m_s == (0.0, 0.0, 0.0) and t.acc_ned_m_s2 == (0.0, 0.0, 0.0)
    assert (t.yaw_rad, t.yaw_rate_rad_s, t.time_s) == (0.5, 0.0, 7.0)


def test_set_position_velocity_ned_2496_feeds_velocity_forward():
    t = decode(position_msg(2496))
    assert t.pos_mode == POS_MODE_POSITION
    assert t.vel_ned_m_s == (0.1, 0.2, 0.3) and t.acc_ned_m_s2 == (0.0, 0.0, 0.0)


def test_set_velocity_ned_2503_is_velocity_mode():
    t = decode(position_msg(2503, pos=(NAN, NAN, NAN)))
    assert t.pos_mode == POS_MODE_VELOCITY
    assert all(math.isnan(v) for v in t.pos_ned_m)
    assert t.vel_ned_m_s == (0.1, 0.2, 0.3) and t.yaw_rad == 0.5


def test_position_velocity_acceleration_2048_uses_everything():
    t = decode(position_msg(2048))
    assert t.pos_mode == POS_MODE_POSITION
    assert t.acc_ned_m_s2 == (0.01, 0.02, 0.03) and t.yaw_rad == 0.5 and t.yaw_rate_rad_s == 0.0


def test_set_acceleration_ned_3135_keeps_the_yaw_in_force():
    t = decode(position_msg(3135, pos=(NAN,) * 3, vel=(NAN,) * 3, yaw=NAN, yaw_rate=NAN))
    assert t.pos_mode == POS_MODE_ACCELERATION
    assert t.acc_ned_m_s2 == (0.01, 0.02, 0.03)
    assert (t.yaw_rad, t.yaw_rate_rad_s) == (-1.0, 0.0)


def test_body_velocity_1479_is_turned_by_the_heading_and_integrates_yaw_rate():
    msg = position_msg(1479, frame=mavlink.MAV_FRAME_BODY_NED, pos=(NAN,) * 3, vel=(1.0, 0.0, -0.5), yaw=NAN)
    t = decode(msg, heading_rad=math.pi / 2, yaw_now_rad=0.3)
    assert t.pos_mode == POS_MODE_VELOCITY
    np.testing.assert_allclose(t.vel_ned_m_s, (0.0, 1.0, -0.5), atol=1e-12)  # forward = east when facing east
    assert (t.yaw_rad, t.yaw_rate_rad_s) == (0.3, 0.25)
    assert t.yaw_at(9.0) == pytest.approx(0.3 + 0.25 * 2.0)


def test_local_offset_frame_is_relative_to_the_vehicle():
    t = decode(position_msg(2552, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED))
    assert t.pos_ned_m == (11.0, 22.0, -6.0)


@pytest.mark.parametrize("msg, why", [
    (position_msg(2552 | 512), "FORCE_SET"),
    (position_msg(2552, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT), "coordinate_frame"),
    (position_msg(2552 | 1), "only some position"),
    (position_msg(2552, pos=(1.0, NAN, -3.0)), "y is NaN"),
    (position_msg(2559), "ignores position, velocity and acceleration"),  # only the yaw
])
def test_unusable_position_targets_say_why(msg, why):
    with pytest.raises(SetpointError, match=why):
        decode(msg)


def test_set_attitude_7_normalises_q_and_ignores_rates_and_thrust():
    q = np.array(quat_from_euler(math.radians(10), math.radians(15), 0.0))
    t = setpoints.decode_attitude_target(attitude_msg(7, q=1.02 * q), 3.0)  # within MAX_QUAT_NORM_ERROR
    assert t.att_mode == ATT_MODE_ATTITUDE
    np.testing.assert_allclose(t.quat, q, atol=1e-7)  # float32 on the wire
    assert t.omega_frd_rad_s == (0.0, 0.0, 0.0)


def test_set_attitude_rate_128_with_zero_q_is_rate_mode():
    t = setpoints.decode_attitude_target(attitude_msg(128, q=(0.0, 0.0, 0.0, 0.0)), 3.0)
    assert t.att_mode == ATT_MODE_RATES
    np.testing.assert_allclose(t.omega_frd_rad_s, (0.1, 0.2, 0.3), rtol=1e-6)


@pytest.mark.parametrize("msg, why", [
    (attitude_msg(7, q=(0.0, 0.0, 0.0, 0.0)), "q is zero"),
    (attitude_msg(7, q=(NAN, 0.0, 0.0, 0.0)), r"q\[0\] is NaN"),
    (attitude_msg(7, q=(2.0, 0.0, 0.0, 0.0)), "q has norm 2, not 1"),
    (attitude_msg(128 | 7), "ignores both"),
])
def test_unusable_attitude_targets_say_why(msg, why):
    with pytest.raises(SetpointError, match=why):
        setpoints.decode_attitude_target(msg, 0.0)


def test_setpoint_row_without_attitude_target_is_level_with_the_position_yaw():
    pos = setpoints.PositionTarget(POS_MODE_POSITION, (1.0, 2.0, -3.0), (0.0,) * 3, (0.0,) * 3, 0.5, 0.1, 2.0)
    row = setpoints.setpoint_row(pos, None, 4.0)
    np.testing.assert_allclose(row[SETPOINT["pos_ned_m"]], (1.0, 2.0, -3.0))
    np.testing.assert_allclose(row[SETPOINT["quat"]], quat_from_euler(0.0, 0.0, 0.5 + 0.1 * 2.0))
    np.testing.assert_allclose(row[SETPOINT["omega_frd_rad_s"]], (0.0, 0.0, 0.1))
    assert row[SETPOINT.pos_mode] == POS_MODE_POSITION and row[SETPOINT.att_mode] == ATT_MODE_ATTITUDE


def test_setpoint_row_holds_the_two_targets_independently():
    pos = setpoints.hold((1.0, 2.0, -3.0), 1.2, 0.0)
    att = setpoints.AttitudeTarget(ATT_MODE_RATES, setpoints.IDENTITY, (0.0, 0.3, 0.0), 0.0)
    row = setpoints.setpoint_row(pos, att, 1.0)
    np.testing.assert_allclose(row[SETPOINT["pos_ned_m"]], (1.0, 2.0, -3.0))
    np.testing.assert_allclose(row[SETPOINT["omega_frd_rad_s"]], (0.0, 0.3, 0.0))
    assert row[SETPOINT.att_mode] == ATT_MODE_RATES


@pytest.mark.parametrize("msg, why", [
    (position_msg(2552, pos=(2e4, 0.0, -3.0)), "x 20000 m is beyond"),
    (position_msg(2552, frame=mavlink.MAV_FRAME_LOCAL_OFFSET_NED, pos=(9995.0, 0.0, 0.0)),
     "x ends at 10005 m, beyond the sanity limit 10000 m of home"),
    (position_msg(2503, vel=(0.0, 0.0, 1e3)), "vz 1000 m/s is beyond"),
    (position_msg(1479, frame=mavlink.MAV_FRAME_BODY_NED, yaw_rate=1e9), "yaw_rate"),
    (attitude_msg(128, rates=(0.0, 1e6, 0.0)), "body_pitch_rate"),
])
def test_targets_outside_the_sanity_envelope_are_refused(msg, why):
    with pytest.raises(SetpointError, match=why):
        if msg.get_type() == "SET_ATTITUDE_TARGET":
            setpoints.decode_attitude_target(msg, 0.0)
        else:
            decode(msg)


def test_yaw_is_wrapped():
    assert decode(position_msg(2552, yaw=3 * math.pi + 0.5)).yaw_rad == pytest.approx(-math.pi + 0.5)
