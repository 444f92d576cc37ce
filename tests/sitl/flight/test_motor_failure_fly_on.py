"""Flying on after a motor fails (sitl/flight/motor_failure.py) through the vehicle's MAVLink side (Bench, no
sockets), every run with 20 ms tilt-servo lag (SIM_SRV_TC): the failure detector's ESC check finds the motor, the
attitude target turns to where three rotors share the load, and the mode flies on; COM_ACT_FAIL_ACT's Land and
Terminate instead. The same over UDP through MAVSDK: tests/sitl/flight/test_failures_mavsdk.py
(test_a_motor_failing_with_servo_lag_the_vehicle_flies_on_at_the_weight_sharing_attitude)."""

import math

import numpy as np
import pytest
from mission_support import item, reached, start
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import hovering, offboard_hover, position_target

from tiltsitl.allocation import weight_sharing
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import euler_from_quat
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight.motor_failure import EscCheck, esc_currents_a, turn_towards

LAG = {"SIM_SRV_TC": 0.02}
AF = airframe.load()
SHARE_DEG = np.degrees(weight_sharing.sharing_tilt(AF, 1))   # roll 13.95, pitch 13.56 for rotor 1


def tilt_deg(quat) -> np.ndarray:
    """Angle of the body's z axis from the vertical (deg), per row: no flip while it stays well below 90."""
    q = np.atleast_2d(quat)
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1.0, 1.0)))


def fail_and_fly(b, seconds: float, motor: int = 1, also=lambda: None):
    """SIM_MOT_FAIL = ``motor`` now; the OUT rows of the next ``seconds`` and when the vehicle knew (s after);
    ``also()`` before every step (a setpoint stream)."""
    t0, rows, known = b.fleet.t, [], []
    b.store.set("SIM_MOT_FAIL", motor)

    def each():
        also()
        rows.append(b.fleet.out[0].copy())
        if b.vehicle.fly_on.failed and not known:
            known.append(b.fleet.t - t0)
    b.run(seconds, each)
    return np.array(rows), (known[0] if known else None)


@pytest.mark.parametrize("tilt_on", [1, 0])
def test_a_motor_failing_in_hover_is_found_by_its_esc_and_the_vehicle_tilts_and_holds(tilt_on):
    """Measured (rotor 1 out at 2.5 m, CA_MOTFAIL_TILT 1): found 0.10 s after it stopped (FD_ACT_MOT_TOUT), the
    target turns at 60 deg/s to roll 14.0, pitch 13.6 deg; altitude within 1.5 mm, the place within 0.01 mm.
    Left level (CA_MOTFAIL_TILT 0, PX4's way), the same failure turns the vehicle over within 2 s."""
    b = hovering(CA_MOTFAIL_TILT=tilt_on, **LAG)
    log, known_s = fail_and_fly(b, 2.5 if tilt_on else 2.0)
    assert known_s == pytest.approx(0.1, abs=0.01)                 # FD_ACT_MOT_TOUT 100 ms, then the next step
    texts = b.texts()
    assert "Motor failure detected: motor 1, the allocation keeps it (CA_FAILURE_MODE 0)" in texts
    tilt = tilt_deg(log[:, OUT["quat"]])
    if not tilt_on:
        assert tilt.max() > 90.0
        return
    assert "Flying on 3 rotors without motor 1: tilting to roll 14.0, pitch 13.6 deg (CA_MOTFAIL_TILT)" in texts
    err = log[:, OUT["pos_ned_m"]] - (0.0, 0.0, -2.5)
    assert np.abs(err[:, 2]).max() < 0.003 and np.abs(err[:, :2]).max() < 1e-4
    assert tilt.max() < 21.0                                         # no overshoot past the target's 19.4 deg
    np.testing.assert_allclose(np.degrees(euler_from_quat(log[-1, OUT["quat"]]))[:2], SHARE_DEG, atol=0.05)
    assert b.vehicle.mode == modes.HOLD and b.vehicle.armed
    assert log[-1, OUT["motor_rad_s"]][2] > 300.0                    # rotor 3 (opposite) carries its share


def test_a_motor_failing_in_offboard_the_position_stream_is_flown_on():
    """OFFBOARD on SET_POSITION_TARGET_LOCAL_NED (MAVSDK's set_position_ned) at 2 m; rotor 4 stops. Measured:
    found after 0.10 s, held within 2.3 mm (0.003 mm across), at roll -13.9, pitch 13.6 deg, still in OFFBOARD."""
    b = offboard_hover(3.0, z=-2.0, **LAG)
    log, known_s = fail_and_fly(b, 2.5, motor=4, also=lambda: b.send(position_target(0.0, 0.0, -2.0)))
    assert known_s == pytest.approx(0.1, abs=0.01)
    assert "Flying on 3 rotors without motor 4: tilting to roll -14.0, pitch 13.6 deg (CA_MOTFAIL_TILT)" in b.texts()
    assert np.abs(log[:, OUT["pos_ned_m"]] - (0.0, 0.0, -2.0)).max() < 0.003
    assert tilt_deg(log[:, OUT["quat"]]).max() < 21.0 and b.vehicle.mode == modes.OFFBOARD


def test_a_motor_failing_on_a_mission_leg_and_the_mission_flies_on():
    """A 12 m leg north at 2.5 m (MPC_XY_CRUISE 5 m/s); rotor 2 stops 8 m along, slowing for the waypoint.
    Measured: altitude within 1 mm of the mission's path, tilt under 20 deg, the leg and the way back flown.
    (Stopped earlier on the leg, at 2 or 5 m, the vehicle turns over within 0.1 s, before any detector could
    know, and the same with CA_MOTFAIL_TILT 0: the tilt servo of the rotor opposite lags its command as that
    turns through 180 deg; docs/control.md, "Three rotors".)"""
    b = start([item(0, mavlink.MAV_CMD_NAV_TAKEOFF, z=2.5), item(1, north=12.0, z=2.5), item(2, north=0.0, z=2.5)],
              **LAG)
    while not (b.vehicle.auto.mission.current == 1 and b.pos_ned_m[0] > 8.0):
        b.step()
        assert b.fleet.t < 15.0, b.texts()
    log, known_s = fail_and_fly(b, 3.5, motor=2)
    assert known_s is not None and known_s < 0.15
    assert "Flying on 3 rotors without motor 2: tilting to roll 14.0, pitch -13.6 deg (CA_MOTFAIL_TILT)" in b.texts()
    z_err = log[:, OUT["pos_ned_m"]][:, 2] - log[:, OUT["sp_pos_ned_m"]][:, 2]
    assert np.abs(z_err).max() < 0.005 and tilt_deg(log[:, OUT["quat"]]).max() < 20.0
    assert b.vehicle.mode == modes.MISSION and 1 in reached(b) and b.vehicle.auto.mission.current == 2   # way back


def test_a_motor_failing_under_case_c_disturbances_and_the_vehicle_holds():
    """Case c's force and moment (eqs. 55-56, SIM_DIST_TYPE 1); rotor 1 stops at t = 5.0 s. Measured: the target
    follows the observer's disturbance estimates (tilt up to 24 deg, moving with them); within 1.1 mm. (At most
    other moments of the disturbance's cycle the failure's first 0.1 s turn the vehicle over, tilted or level:
    docs/control.md, "Flying on after a motor fails".)"""
    b = hovering(SIM_DIST_TYPE=1, **LAG)
    b.run(5.0 - b.fleet.t)
    log, known_s = fail_and_fly(b, 3.0)
    assert known_s == pytest.approx(0.1, abs=0.01)
    err = log[:, OUT["pos_ned_m"]] - (0.0, 0.0, -2.5)
    assert np.abs(err).max() < 0.003 and tilt_deg(log[:, OUT["quat"]]).max() < 30.0
    assert b.vehicle.mode == modes.HOLD and b.vehicle.armed


def test_com_act_fail_act_land_lands_on_three_rotors_and_disarms():
    """Measured: down from 2.5 m at 2 m/s still tilted (under 20 deg), disarmed at the touchdown."""
    b = hovering(COM_ACT_FAIL_ACT=2, COM_FAIL_ACT_T=0.0, MPC_LAND_SPEED=2.0, COM_DISARM_LAND=0.5, **LAG)
    log, _ = fail_and_fly(b, 4.0)
    texts = b.texts()
    assert "Failsafe: motor 1 failed: LAND (COM_ACT_FAIL_ACT)" in texts
    assert "Touchdown on 3 rotors (motor 1 out): disarmed" in texts and not b.vehicle.armed, texts[-4:]
    assert tilt_deg(log[:, OUT["quat"]]).max() < 21.0 and b.pos_ned_m[2] == pytest.approx(0.0, abs=0.01)


def test_com_act_fail_act_terminate_stops_the_motors():
    b = hovering(COM_ACT_FAIL_ACT=4, **LAG)
    fail_and_fly(b, 0.3)
    assert "Failsafe: motor failure: TERMINATE (motors off, COM_ACT_FAIL_ACT 4)" in b.texts()
    assert not b.vehicle.armed


def test_the_esc_check_declares_a_motor_failed_after_its_timeout_and_only_above_its_throttle():
    """PX4's FailureDetector::updateMotorStatus: throttle > FD_ACT_MOT_THR and current < throttle x C2T for longer
    than FD_ACT_MOT_TOUT; the timer restarts whenever either condition is not met."""
    esc = EscCheck()
    throttle, healthy = [0.1, 0.1, 0.1, 0.01], [25.0, 25.0, 25.0, 0.0]   # motor 4: idle, below the threshold
    failing = [25.0, 0.0, 25.0, 0.0]
    assert esc.update(0.0, throttle, healthy, 0.05, 100.0, 0.1) == []
    assert esc.update(0.01, throttle, failing, 0.05, 100.0, 0.1) == []
    assert esc.update(0.10, throttle, failing, 0.05, 100.0, 0.1) == []
    assert esc.update(0.105, throttle, healthy, 0.05, 100.0, 0.1) == []      # one good report: the timer restarts
    assert esc.update(0.11, throttle, failing, 0.05, 100.0, 0.1) == []
    assert esc.update(0.2105, throttle, failing, 0.05, 100.0, 0.1) == [2]
    assert esc.update(0.5, throttle, failing, 0.05, 100.0, 0.1) == [] and esc.failed == [2]


def test_esc_currents_follow_the_rotor_power_and_a_wrong_report_reads_a_tenth():
    """The hover current from the battery's power model, c_d m g sqrt(m g / 4 k_f) / 4 per rotor, over
    efficiency and voltage: 25 A each at 24.3 V (6 cells of 4.05 V) and 70 %."""
    n = AF.hover_motor_rad_s
    i = esc_currents_a([n] * 4, AF.kf_n_s2, AF.cd_m, 0.7, 24.3, wrong=[3])
    w = AF.mass_kg * AF.gravity_m_s2
    expected = AF.cd_m * w * math.sqrt(w / (4 * AF.kf_n_s2)) / 4 / 0.7 / 24.3
    np.testing.assert_allclose(i, [expected, expected, 0.1 * expected, expected], rtol=1e-12)
    assert expected == pytest.approx(25.1, abs=0.1)


def test_the_attitude_target_turns_at_most_the_step_it_is_given():
    a, b = (1.0, 0.0, 0.0, 0.0), (math.cos(0.2), math.sin(0.2), 0.0, 0.0)   # 0.4 rad about x
    q = turn_towards(a, b, 0.1)
    assert 2 * math.acos(q[0]) == pytest.approx(0.1) and q[2] == q[3] == 0.0
    assert turn_towards(a, b, 1.0) == pytest.approx(b)
    assert turn_towards(a, tuple(-c for c in b), 1.0) == pytest.approx(b)   # the same attitude, the short way
