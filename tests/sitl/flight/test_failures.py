"""MAV_CMD_INJECT_FAILURE through the vehicle's MAVLink side (Bench, no sockets): PX4's answers, what each failure
does to the simulated vehicle, and PX4's reaction to it (sitl/flight/failures.py). The MAVSDK Failure plugin
against the real server: tests/sitl/flight/test_failures_mavsdk.py."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, hovering

from tiltsitl.base.layout import OUT
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import modes
from tiltsitl.plant import sensors
from tiltsitl.sitl.flight.failures import DESCEND_ACC_M_S2, NOAID_TIMEOUT_S

INJECT = mavlink.MAV_CMD_INJECT_FAILURE
MOTOR, SERVO = mavlink.FAILURE_UNIT_SYSTEM_MOTOR, mavlink.FAILURE_UNIT_SYSTEM_SERVO
GPS, GYRO, MAG, VIO = (mavlink.FAILURE_UNIT_SENSOR_GPS, mavlink.FAILURE_UNIT_SENSOR_GYRO,
                       mavlink.FAILURE_UNIT_SENSOR_MAG, mavlink.FAILURE_UNIT_SENSOR_VIO)
OK, OFF, STUCK, WRONG = (mavlink.FAILURE_TYPE_OK, mavlink.FAILURE_TYPE_OFF, mavlink.FAILURE_TYPE_STUCK,
                         mavlink.FAILURE_TYPE_WRONG)
ACCEPTED, DENIED, UNSUPPORTED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED, mavlink.MAV_RESULT_UNSUPPORTED
# the row's failure columns, from motor_removed to the end
FAILURE_COLUMNS = slice(ROW.motor_removed, ROW.size)
ENABLED = {"SYS_FAILURE_EN": 1}


def inject(b: Bench, unit, type_, instance) -> int:
    return b.command(INJECT, unit, type_, instance)[0].result


def health(b: Bench) -> int:
    _, replies = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_SYS_STATUS)
    return [m for m in replies if m.get_type() == "SYS_STATUS"][-1].onboard_control_sensors_health


def motor_speeds(b: Bench) -> np.ndarray:
    return b.fleet.out[0][OUT["motor_rad_s"]].copy()


def run_until(b: Bench, condition, seconds: float) -> None:
    end = b.fleet.t + seconds
    while not condition() and b.fleet.t < end:
        b.step()
    assert condition(), b.texts()


def test_disabled_it_is_denied_aloud_and_changes_nothing():
    b = Bench()
    before = b.fleet.row[0, FAILURE_COLUMNS].copy()
    assert inject(b, MOTOR, OFF, 1) == DENIED
    assert b.texts()[-1] == "Failure injection disabled (SYS_FAILURE_EN 0)"
    np.testing.assert_array_equal(b.fleet.row[0, FAILURE_COLUMNS], before)


@pytest.mark.parametrize("params, args, result, text", [
    ({}, (MOTOR, OFF, 7), DENIED, "Failure injection denied: no motor 7: this vehicle has motors 1-4 (0: all)"),
    ({}, (SERVO, STUCK, 5), DENIED, "Failure injection denied: no servo 5: this vehicle has servos 1-4 (0: all)"),
    ({"SIM_SENS_PRESET": 2}, (GYRO, OFF, 2), DENIED, "Failure injection denied: no gyro 2: this vehicle has one gyro "
                                                     "(0: all)"),
    ({}, (200, OFF, 0), DENIED, "Failure injection denied: no failure unit 200 in MAVLink"),
    ({}, (MOTOR, 9, 1), DENIED, "Failure injection denied: no failure type 9 in MAVLink"),
    ({}, (math.nan, OFF, 1), DENIED, "Failure injection denied: param1 (unit), param2 (type) and param3 (instance) "
                                     "must be numbers"),
    ({}, (mavlink.FAILURE_UNIT_SYSTEM_BATTERY, OFF, 2), DENIED, "Failure injection denied: no battery 2: this "
                                                               "vehicle has one battery (0: all)"),
    ({}, (mavlink.FAILURE_UNIT_SYSTEM_BATTERY, STUCK, 0), UNSUPPORTED, "Failure battery stuck unsupported: the "
                                                                       "battery takes off, ok"),
    ({}, (mavlink.FAILURE_UNIT_SENSOR_BARO, OFF, 0), UNSUPPORTED, "Failure baro off unsupported: this vehicle does "
                                                                  "not simulate its baro"),
    ({}, (MOTOR, mavlink.FAILURE_TYPE_GARBAGE, 1), UNSUPPORTED, "Failure motor garbage unsupported: the motor takes "
                                                                "off, stuck, wrong, ok"),
    ({"SIM_SENS_PRESET": 1}, (VIO, WRONG, 0), UNSUPPORTED, "Failure vio wrong unsupported: the vio takes off, stuck, ok"),
    ({}, (GPS, STUCK, 0), UNSUPPORTED, "Failure GPS stuck unsupported: no GPS with SIM_SENS_PRESET 0 (no sensor "
                                       "model)"),
    ({"SIM_SENS_PRESET": 1}, (GPS, OFF, 0), UNSUPPORTED, "Failure GPS off unsupported: no GPS with SIM_SENS_PRESET 1 "
                                                         "(motion capture)"),
])
def test_what_the_vehicle_lacks_is_refused_aloud_and_changes_nothing(params, args, result, text):
    b = Bench(**ENABLED, **params)
    before = b.fleet.row[0, FAILURE_COLUMNS].copy()
    assert inject(b, *args) == result
    assert b.texts()[-1] == text
    np.testing.assert_array_equal(b.fleet.row[0, FAILURE_COLUMNS], before)


def test_motor_off_detected_removed_from_the_allocation_then_land_as_com_act_fail_act_says():
    """PX4's own test (MAVSDK tests, "Quad single motor failure lands"): CA_FAILURE_MODE 1, COM_ACT_FAIL_ACT 2."""
    b = hovering(**ENABLED, CA_FAILURE_MODE=1, COM_ACT_FAIL_ACT=2, COM_FAIL_ACT_T=1)
    here = b.pos_ned_m.copy()
    assert health(b) & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert inject(b, MOTOR, OFF, 1) == ACCEPTED
    b.run(0.9)   # the failsafe's HOLD of COM_FAIL_ACT_T: three rotors hold the pose as four did
    texts = b.texts()
    assert texts[-4:] == ["Failure injected: motor 1 off",
                          "Motor failure detected: motor 1, the allocation does without it (CA_FAILURE_MODE 1)",
                          "Flying on 3 rotors without motor 1: tilting to roll 14.0, pitch 13.6 deg (CA_MOTFAIL_TILT)",
                          "Failsafe: motor 1 failed: HOLD, LAND in 1 s (COM_ACT_FAIL_ACT)"]
    assert b.fleet.row[0, ROW.motor_removed] == 1 and motor_speeds(b)[0] == 0.0
    np.testing.assert_allclose(b.pos_ned_m, here, atol=1e-3)
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    run_until(b, lambda: b.vehicle.mode == modes.LAND, 0.2)
    run_until(b, lambda: not b.vehicle.armed, 8.0)
    assert "Touchdown on 3 rotors (motor 1 out): disarmed" in b.texts()   # sitl/flight/motor_failure.py
    assert inject(b, MOTOR, OK, 0) == ACCEPTED
    b.run(0.6)   # and the touchdown's saturation episode over (actuators.SAT_CLEAR_S)
    assert b.fleet.row[0, ROW.motor_removed] == 0 and health(b) & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


@pytest.mark.parametrize("action, text, mode, armed", [
    (1, "Failsafe: motor 2 failed: HOLD (COM_ACT_FAIL_ACT)", modes.HOLD, True),
    (3, "Failsafe: motor 2 failed: Return (AUTO.RTL) (COM_ACT_FAIL_ACT)", modes.RTL, True),
    (4, "Failsafe: motor failure: TERMINATE (motors off, COM_ACT_FAIL_ACT 4)", modes.HOLD, False),
])
def test_com_act_fail_act_picks_the_reaction_to_a_detected_motor_failure(action, text, mode, armed):
    b = hovering(**ENABLED, CA_FAILURE_MODE=1, COM_ACT_FAIL_ACT=action, COM_FAIL_ACT_T=0)
    assert inject(b, MOTOR, OFF, 2) == ACCEPTED
    b.step()
    assert text in b.texts() and b.vehicle.mode == mode and b.vehicle.armed == armed


def test_motor_off_with_px4_defaults_the_allocation_keeps_four_and_the_observer_carries_the_loss():
    """CA_FAILURE_MODE 0, COM_ACT_FAIL_ACT 0 (PX4's defaults): a warning only; the motor is stopped while the
    allocation still commands it, and the force observer takes the missing thrust for a disturbance."""
    b = hovering(**ENABLED)
    here = b.pos_ned_m.copy()
    assert inject(b, MOTOR, OFF, 3) == ACCEPTED
    peak = 0.0
    for _ in range(1000):   # 2 s
        b.step()
        peak = max(peak, float(np.linalg.norm(b.pos_ned_m - here)))
        assert motor_speeds(b)[2] == 0.0
    assert "Motor failure: warning only (COM_ACT_FAIL_ACT 0)" in b.texts()
    assert b.fleet.row[0, ROW.motor_removed] == 0 and b.vehicle.mode == modes.HOLD
    assert 1e-3 < peak < 0.05   # measured: 2 cm (with the motor removed: under 1 mm)


def test_a_stuck_motor_holds_its_speed_whatever_it_is_commanded_and_is_not_detected():
    b = hovering(**ENABLED)
    assert inject(b, MOTOR, STUCK, 2) == ACCEPTED
    held = float(b.fleet.row[0, ROW.motor_hold_rad_s + 1])
    assert held == pytest.approx(motor_speeds(b)[1], abs=0.0) and held > 100.0
    b.command(mavlink.MAV_CMD_NAV_LAND)
    others = []
    for _ in range(500):   # 1 s of the descent
        b.step()
        assert motor_speeds(b)[1] == held
        others.append(motor_speeds(b)[[0, 2, 3]])
    assert np.ptp(np.array(others), axis=0).max() > 1.0   # the others follow their commands
    assert not any(t.startswith("Motor failure detected") for t in b.texts())
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert inject(b, MOTOR, OK, 2) == ACCEPTED
    b.run(0.1)
    assert motor_speeds(b)[1] != held and math.isnan(b.fleet.row[0, ROW.motor_hold_rad_s + 1])


def test_a_motor_with_a_wrong_esc_report_runs_on_and_is_detected_failed():
    """PX4 SITL's WRONG falsifies only the ESC report (FailureInjector::manipulateEscStatus)."""
    b = hovering(**ENABLED)
    assert inject(b, MOTOR, WRONG, 4) == ACCEPTED
    b.run(0.5)
    assert "Motor failure detected: motor 4, the allocation keeps it (CA_FAILURE_MODE 0)" in b.texts()
    assert motor_speeds(b)[3] > 100.0 and math.isnan(b.fleet.row[0, ROW.motor_hold_rad_s + 3])
    b.store.set("CA_FAILURE_MODE", 1)   # (the PARAM protocol's types are tests/sitl/protocol/test_autopilot.py's)
    b.run(0.1)   # the healthy motor 4 is now left out: the allocation stops it
    assert b.fleet.row[0, ROW.motor_removed] == 4 and motor_speeds(b)[3] == 0.0


def test_a_stuck_tilt_servo_holds_its_angle_while_the_others_turn_against_a_side_force():
    b = hovering(**ENABLED)
    assert inject(b, SERVO, STUCK, 1) == ACCEPTED
    tilt0 = b.fleet.out[0][OUT["tilt_rad"]].copy()
    here = b.pos_ned_m.copy()
    for name, value in (("SIM_DIST_FY", 3.0), ("SIM_DIST_TYPE", 2)):   # 3 N east: the rotors tilt to meet it
        b.store.set(name, value)
    peak = 0.0
    for _ in range(1000):   # 2 s
        b.step()
        assert b.fleet.out[0][OUT["tilt_rad"]][0] == tilt0[0]
        peak = max(peak, float(np.linalg.norm(b.pos_ned_m - here)))
    assert np.abs(b.fleet.out[0][OUT["tilt_rad"]][1:] - tilt0[1:]).max() > math.radians(1.0)
    assert peak < 0.1 and not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert inject(b, SERVO, OK, 0) == ACCEPTED
    b.run(0.5)
    assert b.fleet.out[0][OUT["tilt_rad"]][0] != tilt0[0] and health(b) & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


def test_a_stuck_gyro_gives_its_last_reading_and_its_health_bit_clears():
    b = hovering(**ENABLED, SIM_SENS_PRESET=2)
    assert inject(b, GYRO, STUCK, 1) == ACCEPTED
    held = b.fleet.row[0, ROW["held_gyro_rad_s"]].copy()
    np.testing.assert_array_equal(held, b.fleet.out[0][OUT["est_omega_frd_rad_s"]])
    truth = []
    for _ in range(100):
        b.step()
        np.testing.assert_array_equal(b.fleet.out[0][OUT["est_omega_frd_rad_s"]], held)
        truth.append(b.fleet.out[0][OUT["omega_frd_rad_s"]].copy())
    assert np.ptp(np.array(truth), axis=0).max() > 0.0   # the body's rate moves on; the reading does not
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert inject(b, GYRO, OK, 0) == ACCEPTED
    b.step()
    assert not np.array_equal(b.fleet.out[0][OUT["est_omega_frd_rad_s"]], held)
    assert health(b) & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO


def test_a_stuck_accelerometer_holds_the_specific_force_of_the_hover():
    """In a steady hover (noise-free sensors) the specific force is minus gravity along body z."""
    b = hovering(**ENABLED, SIM_SENS_PRESET=2, **{name: 0 for name in sensors.PRESET_FIELDS[:6]})
    assert inject(b, mavlink.FAILURE_UNIT_SENSOR_ACCEL, STUCK, 0) == ACCEPTED
    np.testing.assert_allclose(b.fleet.row[0, ROW["held_accel_m_s2"]], (0.0, 0.0, -b.fleet.airframe.gravity_m_s2),
                               atol=0.02)
    assert b.fleet.row[0, ROW["sens_fail"]][sensors.FAIL_ACCEL] == sensors.FAIL_STUCK
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL


def test_gps_off_the_position_is_lost_after_the_no_aiding_time_and_the_vehicle_descends_as_px4():
    """GNSS preset; no fix: the estimator dead-reckons on the IMU for EKF2_NOAID_TOUT, then no mode that needs a
    position can run and the vehicle descends (PX4's Descend without a vertical velocity: 0.3 m/s^2 down, level)
    until the land detector disarms. Its true descent accelerates at 0.3 m/s^2 less the accelerometer's vertical
    turn-on bias (the observer takes the bias of its dead-reckoned velocity for a disturbance): measured from
    the true heights against that closed form."""
    b = hovering(**ENABLED, SIM_SENS_PRESET=2)
    assert inject(b, GPS, OFF, 0) == ACCEPTED
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    t_off = b.fleet.t
    run_until(b, lambda: b.vehicle.mode == modes.LAND, NOAID_TIMEOUT_S + 0.1)
    assert b.fleet.t - t_off == pytest.approx(NOAID_TIMEOUT_S, abs=0.01)
    assert b.texts()[-2:] == ["Local position lost: no position fix for 5 s",
                              "Failsafe: no local position: Descend at 0.3 m/s^2 (AUTO.LAND)"]
    b.run(2.0)   # the observer settles on the new setpoint
    t, z = [], []
    for _ in range(500):   # 1 s, in the air
        b.step()
        t.append(b.fleet.t)
        z.append(b.fleet.out[0][OUT.pos_ned_m + 2])
    assert z[-1] < -0.2
    acc_z = 2.0 * np.polyfit(t, z, 2)[0]
    bias_z = sensors.sensors_of(b.fleet.row[0], 0).acc_bias[2]
    assert acc_z == pytest.approx(DESCEND_ACC_M_S2 - bias_z, abs=0.03), (acc_z, bias_z)
    assert inject(b, GPS, OK, 0) == ACCEPTED   # the descent goes on to the ground (the landing: the MAVSDK test)
    b.step()
    assert b.texts()[-1] == "Position fix regained: local position valid" and health(b) & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    b.run(0.5)
    assert b.vehicle.mode == modes.LAND


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_with_ideal_sensors_gps_off_still_loses_the_position_and_descends_exactly_at_px4s_rate():
    """SIM_SENS_PRESET 0 (the default): the ideal IMU's dead reckoning is exact, so the controllers keep the truth,
    but the flight logic loses the position after EKF2_NOAID_TOUT as PX4 SITL's default vehicle does (MAVSDK's
    failure_injection example): Descend, whose true acceleration is then PX4's 0.3 m/s^2 exactly (no bias)."""
    b = hovering(**ENABLED)
    assert inject(b, GPS, OFF, 0) == ACCEPTED
    t_off = b.fleet.t
    run_until(b, lambda: b.vehicle.mode == modes.LAND, NOAID_TIMEOUT_S + 0.1)
    assert b.fleet.t - t_off == pytest.approx(NOAID_TIMEOUT_S, abs=0.01)
    b.run(2.0)
    t, z = [], []
    for _ in range(500):
        b.step()
        t.append(b.fleet.t)
        z.append(b.fleet.out[0][OUT.pos_ned_m + 2])
    assert 2.0 * np.polyfit(t, z, 2)[0] == pytest.approx(DESCEND_ACC_M_S2, abs=0.01)
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_GPS


def test_a_wrong_gps_fix_is_rejected_as_ekf2_rejects_it_and_the_position_is_lost_as_without_one():
    """PX4 SITL's GPS WRONG moves the fix by 1 deg and 100 m: EKF2's gate rejects every sample."""
    b = hovering(**ENABLED, SIM_SENS_PRESET=2)
    assert inject(b, GPS, WRONG, 1) == ACCEPTED
    b.step()
    assert b.texts()[-2:] == ["Failure injected: GPS wrong",
                              "GPS fix rejected: it jumped 1 deg and 100 m (beyond EKF2's innovation gate)"]
    assert b.fleet.row[0, ROW["sens_fail"]][sensors.FAIL_POS] == sensors.FAIL_OFF
    assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_GPS
    run_until(b, lambda: b.vehicle.mode == modes.LAND, NOAID_TIMEOUT_S + 0.1)
    assert "Local position lost: no position fix for 5 s" in b.texts()


@pytest.mark.parametrize("preset, unit", [(2, MAG), (1, VIO)])
def test_an_external_aid_off_gives_no_fix_and_the_estimate_runs_on_the_imu(preset, unit):
    """The GNSS preset's heading aid (mag): its attitude part; motion capture (vio): position and attitude. With
    no fix the estimate is the IMU's prediction alone: with a noise-free IMU, the motion itself."""
    quiet = {name: 0 for name in sensors.PRESET_FIELDS[:6]}   # every noise and bias
    b = Bench(**ENABLED, SIM_SENS_PRESET=preset, **quiet)
    b.run(0.1)
    assert inject(b, unit, OFF, 0) == ACCEPTED
    channels = b.fleet.row[0, ROW["sens_fail"]]
    assert channels[sensors.FAIL_ATT] == sensors.FAIL_OFF
    assert channels[sensors.FAIL_POS] == (sensors.FAIL_OFF if unit == VIO else sensors.FAIL_NONE)
    if unit == MAG:
        assert not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    b.run(2.0)   # climbing
    out = b.fleet.out[0]
    assert abs(float(np.dot(out[OUT["est_quat"]], out[OUT["quat"]]))) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(out[OUT["est_pos_ned_m"]], out[OUT["pos_ned_m"]], atol=1e-6)
    assert b.pos_ned_m[2] < -0.3
    assert inject(b, unit, OK, 1) == ACCEPTED
    assert not b.fleet.row[0, ROW["sens_fail"]].any()
    if unit == MAG:
        assert health(b) & mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG


def test_random_injections_are_each_answered_and_never_break_the_vehicle():
    """Hostile input: 150 seeded injections of units, types and instances valid and not (NaN, inf, fractions,
    numbers MAVLink lacks), 20 ms apart, in flight with the GNSS preset: each gets one COMMAND_ACK, no handler
    fails, the state stays finite."""
    rng = np.random.default_rng(19)
    b = hovering(**ENABLED, SIM_SENS_PRESET=2, CA_FAILURE_MODE=1)
    answered = set()
    for _ in range(150):
        unit = rng.choice([0, 1, 2, 3, 4, 6, 8, 100, 101, 102, 105, rng.uniform(-1e3, 1e3), math.nan, math.inf])
        type_ = rng.choice([0, 1, 2, 3, 4, 7, rng.uniform(-20, 20), math.nan])
        instance = rng.choice([0, 1, 2, 4, 7, -1, 1e12, rng.uniform(-5, 5), math.nan])
        answered.add(inject(b, float(unit), float(type_), float(instance)))
        b.run(0.02)
    assert answered == {ACCEPTED, DENIED, UNSUPPORTED}
    state = np.concatenate([b.fleet.out[0][OUT[name]] for name in ("pos_ned_m", "vel_ned_m_s", "quat",
                                                                  "omega_frd_rad_s", "est_pos_ned_m")])
    assert b.autopilot.handler_errors == 0 and np.isfinite(state).all()


def test_battery_off_reads_the_empty_pack_takes_the_emergency_action_and_ok_clears_it():
    """PX4's FAILURE_UNIT_SYSTEM_BATTERY OFF (BatterySimulator.cpp): the empty cell voltage; COM_LOW_BAT_ACT 2
    lands at the emergency level; the BATTERY health bit clears while it holds."""
    b = hovering(**ENABLED, COM_LOW_BAT_ACT=2, COM_FAIL_ACT_T=0.0)
    assert inject(b, mavlink.FAILURE_UNIT_SYSTEM_BATTERY, OFF, 0) == ACCEPTED
    b.run(0.2)
    get = b.store.get
    assert b.vehicle.battery.state.voltage_v == pytest.approx(get("BAT1_N_CELLS") * get("BAT1_V_EMPTY"))
    assert b.vehicle.mode == modes.LAND and not health(b) & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
    assert inject(b, mavlink.FAILURE_UNIT_SYSTEM_BATTERY, OK, 0) == ACCEPTED
    b.run(0.1)
    assert b.vehicle.battery.state.soc > 0.9 and health(b) & mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
