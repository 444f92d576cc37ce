"""The vehicle's flight logic on the real core, driven through its MAVLink side without sockets:
arming checks, modes, takeoff and landing, the offboard setpoints and their loss failsafe."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, position_target

from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import attitude_error_rad, quat_from_euler
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import modes

ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
ARM = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = mavlink.MAV_CMD_DO_SET_MODE
CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
ATTITUDE_ONLY = 7    # MAVSDK set_attitude


def attitude_target(q, type_mask=ATTITUDE_ONLY, rates=(0.0, 0.0, 0.0)):
    return mavlink.MAVLink_set_attitude_target_message(0, 1, 1, type_mask, list(q), *rates, 0.5)


def mode_of(main, sub=0):
    return float(main), float(sub)


def offboard(bench):
    return bench.command(SET_MODE, CUSTOM, modes.MAIN_OFFBOARD, 0)[0].result


def attitude(bench):
    return bench.fleet.out[0][OUT.quat:OUT.quat + 4]


@pytest.fixture
def armed():
    b = Bench()
    assert b.command(ARM, 1)[0].result == ACCEPTED
    return b


def test_starts_disarmed_on_the_ground_in_hold():
    b = Bench()
    b.run(0.5)
    assert not b.vehicle.armed and b.vehicle.mode == modes.HOLD and b.vehicle.landed
    assert b.fleet.row[0, ROW.armed] == 0.0
    assert b.vehicle.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND
    np.testing.assert_allclose(b.pos_ned_m, 0.0, atol=1e-12)


def test_arming_on_the_ground_holds_the_ground_and_disarming_there_is_allowed(armed):
    armed.run(1.0)
    assert armed.fleet.row[0, ROW.armed] == 1.0
    assert armed.vehicle.landed and abs(armed.pos_ned_m[2]) < 1e-9
    assert armed.command(ARM, 0)[0].result == ACCEPTED
    assert not armed.vehicle.armed and "Disarmed" in armed.texts()


def test_takeoff_climbs_to_mis_takeoff_alt_then_holds_and_land_disarms(armed):
    assert armed.command(mavlink.MAV_CMD_NAV_TAKEOFF)[0].result == ACCEPTED
    assert armed.vehicle.mode == modes.TAKEOFF
    armed.run(0.5)
    assert armed.vehicle.landed_state == mavlink.MAV_LANDED_STATE_TAKEOFF
    armed.run(3.5)
    assert armed.vehicle.mode == modes.HOLD
    assert armed.pos_ned_m[2] == pytest.approx(-2.5, abs=0.1)
    assert any("Takeoff complete" in t for t in armed.texts())
    assert armed.vehicle.landed_state == mavlink.MAV_LANDED_STATE_IN_AIR

    assert armed.command(mavlink.MAV_CMD_NAV_LAND)[0].result == ACCEPTED
    armed.run(1.0)
    assert armed.vehicle.landed_state == mavlink.MAV_LANDED_STATE_LANDING
    armed.run(9.0)   # down, then landed (5/3 LNDMC_TRIG_TIME) and disarmed COM_DISARM_LAND later
    assert not armed.vehicle.armed and armed.vehicle.landed and armed.vehicle.mode == modes.HOLD
    assert any("Landing complete" in t for t in armed.texts())


def test_takeoff_commanded_while_disarmed_starts_when_armed():
    b = Bench()
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF)[0].result == ACCEPTED
    b.run(1.0)
    assert b.vehicle.mode == modes.TAKEOFF and b.vehicle.landed
    b.command(ARM, 1)
    b.run(3.5)
    assert b.vehicle.mode == modes.HOLD and b.pos_ned_m[2] == pytest.approx(-2.5, abs=0.1)


def test_takeoff_altitude_is_amsl_in_param7(armed):
    alt_amsl = armed.store.get("SIM_HOME_ALT") + 1.5
    assert armed.command(mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, alt_amsl)[0].result == ACCEPTED
    armed.run(3.0)
    assert armed.pos_ned_m[2] == pytest.approx(-1.5, abs=0.1)


def test_no_disarm_in_flight_unless_forced_with_21196(armed):
    armed.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    armed.run(3.0)
    ack, _ = armed.command(ARM, 0)
    assert ack.result == DENIED and armed.vehicle.armed
    assert any("in flight" in t for t in armed.texts())
    assert armed.command(ARM, 0, 21196)[0].result == ACCEPTED
    assert not armed.vehicle.armed
    armed.run(0.3)
    assert armed.fleet.out[0][OUT.vel_ned_m_s + 2] > 2.0  # motors stopped: it falls


def test_arming_in_the_air_is_denied(armed):
    armed.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    armed.run(3.0)
    armed.command(ARM, 0, 21196)
    armed.run(0.2)
    assert armed.command(ARM, 1)[0].result == DENIED


def test_offboard_is_refused_until_setpoints_stream(armed):
    assert offboard(armed) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert armed.vehicle.mode == modes.HOLD
    assert any("Offboard rejected" in t for t in armed.texts())
    armed.send(position_target(0, 0, -2))
    assert offboard(armed) == ACCEPTED and armed.vehicle.mode == modes.OFFBOARD


def test_setpoint_loss_beyond_com_of_loss_t_fails_safe_to_hold(armed):
    stream = lambda: armed.send(position_target(1, 0, -2))  # noqa: E731 - at every step: a dense stream
    stream()
    offboard(armed)
    armed.run(3.0, each=stream)
    last_setpoint_s = armed.fleet.t
    armed.run(0.95)
    assert armed.vehicle.mode == modes.OFFBOARD
    armed.run(0.1)
    assert armed.vehicle.mode == modes.HOLD
    assert any("Failsafe" in t and "COM_OF_LOSS_T" in t for t in armed.texts())
    here = armed.pos_ned_m.copy()
    armed.run(2.0)
    np.testing.assert_allclose(armed.pos_ned_m, here, atol=0.05)  # holds where it was
    assert armed.fleet.t - last_setpoint_s > 1.0


def test_com_of_loss_t_is_read_at_run_time(armed):
    armed.store.set("COM_OF_LOSS_T", 0.3)
    armed.send(position_target(0, 0, -1))
    offboard(armed)
    armed.run(0.35)
    assert armed.vehicle.mode == modes.HOLD


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_position_and_attitude_targets_are_tracked_independently(armed):
    q_tilt = quat_from_euler(math.radians(10), math.radians(15), math.radians(30))
    both = lambda: (armed.send(position_target(1, -1, -2, yaw=1.0)), armed.send(attitude_target(q_tilt)))  # noqa
    both()
    offboard(armed)
    armed.run(6.0, each=both)
    np.testing.assert_allclose(armed.pos_ned_m, (1, -1, -2), atol=0.02)
    assert math.degrees(attitude_error_rad(attitude(armed), q_tilt)) < 0.5  # the position's yaw 1.0 is not used

    # the attitude stream alone with THROTTLE_IGNORE: the position target stays in force (without it the
    # scalar thrust would fly once the positions stop: tests/sitl/flight/test_attitude_offboard.py)
    q_other = quat_from_euler(math.radians(-10), 0.0, 0.0)
    throttle_ignored = ATTITUDE_ONLY | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    armed.run(3.0, each=lambda: armed.send(attitude_target(q_other, type_mask=throttle_ignored)))
    assert armed.vehicle.mode == modes.OFFBOARD
    np.testing.assert_allclose(armed.pos_ned_m, (1, -1, -2), atol=0.02)
    assert math.degrees(attitude_error_rad(attitude(armed), q_other)) < 0.5

    # the attitude stream stops, positions go on: level with the position target's yaw, no failsafe
    armed.run(4.0, each=lambda: armed.send(position_target(1, -1, -2, yaw=1.0)))
    assert armed.vehicle.mode == modes.OFFBOARD
    assert math.degrees(attitude_error_rad(attitude(armed), quat_from_euler(0.0, 0.0, 1.0))) < 0.5


def test_body_rate_targets_with_zero_q_turn_the_vehicle(armed):
    armed.send(position_target(0, 0, -2))
    offboard(armed)
    armed.run(3.0, each=lambda: armed.send(position_target(0, 0, -2)))
    yaw_rate = 0.5
    rates = lambda: armed.send(attitude_target((0, 0, 0, 0), type_mask=128, rates=(0.0, 0.0, yaw_rate)))  # noqa
    armed.run(2.0, each=rates)
    omega = armed.fleet.out[0][OUT.omega_frd_rad_s:OUT.omega_frd_rad_s + 3]
    np.testing.assert_allclose(omega, (0.0, 0.0, yaw_rate), atol=0.01)
    assert not any("rejected" in t for t in armed.texts())


def test_unusable_setpoints_are_reported_not_applied(armed):
    armed.send(attitude_target((0, 0, 0, 0), type_mask=ATTITUDE_ONLY))
    assert armed.vehicle.attitude_target is None
    assert any("SET_ATTITUDE_TARGET rejected: q is zero" in t for t in armed.texts())
    assert offboard(armed) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED


def test_unsupported_modes_are_refused_and_hold_is_px4_auto_loiter():
    b = Bench()
    assert b.command(SET_MODE, CUSTOM, modes.MAIN_ACRO)[0].result == mavlink.MAV_RESULT_UNSUPPORTED
    assert b.command(SET_MODE, CUSTOM, modes.MAIN_AUTO, modes.SUB_AUTO_LOITER)[0].result == ACCEPTED
    assert b.vehicle.mode == modes.HOLD == 50593792
