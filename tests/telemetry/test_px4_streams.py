"""The messages PX4 SITL streams or answers on request (HIL_STATE_QUATERNION, GPS_RAW_INT, SCALED_IMU,
VFR_HUD, ODOMETRY, ALTITUDE) and the accelerometer's specific force with the ground's reaction, on the
vehicle's MAVLink side without sockets (``Bench``), each value against an independent fact: the
balance of forces at rest and in a hover, a finite difference of the velocity, the great-circle geodesy of
a known offset, the frame turn of a known heading, the sensor model's own draw."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, great_circle, offboard_hover, position_target, velocity_target

from tiltsitl.base import geodesy
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.wire import RESET_POSE_COMMAND
from tiltsitl.plant import sensors
from tiltsitl.sitl.protocol import streams
from tiltsitl.telemetry import batch_encoder as be
from tiltsitl.telemetry import messages as T

G = 9.81            # the airframe's g
G0 = 9.80665        # the g of a mG (PX4's CONSTANTS_ONE_G)
HOME = geodesy.Home()


def ask(b: Bench, name: str, rate_hz: float) -> None:
    ack, _ = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), 1e6 / rate_hz)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED


def latest(b: Bench, name: str):
    b.read()
    got = [m for m in b.inbox if m.get_type() == name]
    assert got, f"no {name}"
    return got[-1]


def requested(b: Bench, name: str):
    ack, replies = b.command(mavlink.MAV_CMD_REQUEST_MESSAGE, getattr(mavlink, f"MAVLINK_MSG_ID_{name}"))
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    return [m for m in replies if m.get_type() == name][-1]   # the answer comes after what was pending


def imu_z(b: Bench) -> tuple[float, float]:
    """(HIGHRES_IMU zacc m/s^2, SCALED_IMU zacc in m/s^2) now."""
    return requested(b, "HIGHRES_IMU").zacc, requested(b, "SCALED_IMU").zacc * 1e-3 * G0


def test_the_accelerometer_reads_minus_g_at_rest_armed_on_the_ground_hovering_and_after_landing():
    b = Bench(COM_DISARM_LAND=-1.0, COM_DISARM_PRFLT=-1.0)   # stays armed on the ground after the landing
    b.run(0.2)
    assert b.fleet.out[0][OUT.on_ground] == 1.0
    for z in imu_z(b):   # disarmed at rest: the ground carries the weight
        assert z == pytest.approx(-G, abs=0.01)
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == mavlink.MAV_RESULT_ACCEPTED
    b.run(0.5)
    assert b.fleet.out[0][OUT.on_ground] == 1.0
    for z in imu_z(b):   # armed on the ground, rotors spinning below the weight
        assert z == pytest.approx(-G, abs=0.01)
    b.send(position_target(0.0, 0.0, -1.0))
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     modes.MAIN_OFFBOARD)[0].result == mavlink.MAV_RESULT_ACCEPTED
    b.run(4.0, each=lambda: b.send(position_target(0.0, 0.0, -1.0)))
    assert b.fleet.out[0][OUT.on_ground] == 0.0
    for z in imu_z(b):   # hovering: thrust balances the weight, the specific force is -g (mG: 1 digit)
        assert z == pytest.approx(-G, abs=0.03)
    assert b.command(mavlink.MAV_CMD_NAV_LAND)[0].result == mavlink.MAV_RESULT_ACCEPTED
    b.run(4.0)
    assert b.fleet.out[0][OUT.on_ground] == 1.0 and b.vehicle.armed
    free_z = T.specific_force_frd(b.fleet.out[0][OUT["quat"]], b.fleet.out[0][OUT["acc_ned_m_s2"]])[2]
    assert free_z > 0.0   # what the free body would do: the rotors press it into the ground
    for z in imu_z(b):   # landed and armed: the ground's reaction is in it
        assert z == pytest.approx(-G, abs=0.01)


def test_in_a_known_acceleration_the_imu_and_ground_truth_match_the_finite_difference_of_the_velocity():
    b = offboard_hover(3.0)
    for name in ("HIGHRES_IMU", "HIL_STATE_QUATERNION", "SCALED_IMU", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION"):
        ask(b, name, 50.0)   # asked at one instant: sampled together
    b.read()
    b.inbox.clear()
    b.run(1.0, each=lambda: b.send(velocity_target(2.0, -1.0, -0.5)))   # accelerating to a new velocity
    b.read()
    msgs = b.inbox   # (what each setpoint's answer read too)
    lpos = {m.time_boot_ms: m for m in msgs if m.get_type() == "LOCAL_POSITION_NED"}
    quat = {m.time_boot_ms: m for m in msgs if m.get_type() == "ATTITUDE_QUATERNION"}
    imu = {round(m.time_usec / 1000): m for m in msgs if m.get_type() == "HIGHRES_IMU"}
    hil = {round(m.time_usec / 1000): m for m in msgs if m.get_type() == "HIL_STATE_QUATERNION"}
    scaled = {m.time_boot_ms: m for m in msgs if m.get_type() == "SCALED_IMU"}
    period = 20
    checked, biggest = 0, 0.0
    for t in sorted(imu):
        if t - period not in lpos or t + period not in lpos or t not in quat:
            continue
        before, after = lpos[t - period], lpos[t + period]
        a = np.array([after.vx - before.vx, after.vy - before.vy, after.vz - before.vz]) / (2 * period * 1e-3)
        q = quat[t]
        f = T.specific_force_frd([q.q1, q.q2, q.q3, q.q4], a, G)
        m = imu[t]
        np.testing.assert_allclose([m.xacc, m.yacc, m.zacc], f, atol=0.25)
        s = scaled[t]
        np.testing.assert_allclose(np.array([s.xacc, s.yacc, s.zacc]) * 1e-3 * G0, f, atol=0.25)
        h = hil[t]
        np.testing.assert_allclose(np.array([h.xacc, h.yacc, h.zacc]) * 1e-3 * G0, a, atol=0.25)
        biggest = max(biggest, float(np.linalg.norm(a)))
        checked += 1
    assert checked >= 40
    assert biggest > 1.0   # a test with teeth: a real acceleration, not a hover


def test_ground_truth_gps_and_the_estimate_put_a_known_offset_where_the_geodesy_says():
    b = Bench()
    ack, _ = b.command(RESET_POSE_COMMAND, 30.0, 40.0, 0.0, 0.0, 0.0, 90.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    b.run(0.1)
    hil, gps, alt, odo, hud = (requested(b, name) for name in
                               ("HIL_STATE_QUATERNION", "GPS_RAW_INT", "ALTITUDE", "ODOMETRY", "VFR_HUD"))
    for m in (hil, gps):
        # the great circle from home (haversine, the same sphere): 50 m at a bearing of atan2(40, 30)
        distance, bearing = great_circle(HOME, m.lat * 1e-7, m.lon * 1e-7)
        assert distance == pytest.approx(50.0, abs=0.02)
        assert bearing == pytest.approx(math.degrees(math.atan2(40.0, 30.0)), abs=0.01)
        assert m.alt == round(HOME.alt_m * 1e3)
    # PX4 SITL's receiver: a 3-D fix, its dilutions and accuracies, 10 satellites, at rest no speed
    assert (gps.fix_type, gps.eph, gps.epv, gps.satellites_visible, gps.h_acc, gps.v_acc, gps.vel_acc, gps.vel) == \
        (mavlink.GPS_FIX_TYPE_3D_FIX, 70, 110, 10, 900, 1780, 400, 0)
    # the true attitude: yaw 90 deg; at rest on the ground the acceleration is 0 (the ground holds it)
    assert hil.attitude_quaternion == pytest.approx([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], abs=1e-6)
    assert (hil.xacc, hil.yacc, hil.zacc, hil.ind_airspeed, hil.true_airspeed) == (0, 0, 0, 0, 0)
    assert (alt.altitude_amsl, alt.altitude_local, alt.altitude_relative) == pytest.approx((HOME.alt_m, 0.0, 0.0))
    assert math.isnan(alt.altitude_terrain) and math.isnan(alt.bottom_clearance)
    assert (odo.x, odo.y, odo.z) == pytest.approx((30.0, 40.0, 0.0), abs=1e-6)
    assert (odo.frame_id, odo.child_frame_id, odo.estimator_type) == \
        (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT)
    assert math.isnan(odo.pose_covariance[0]) and math.isnan(odo.velocity_covariance[0])
    assert (hud.heading, hud.throttle, hud.alt, hud.groundspeed, hud.climb) == (90, 0, pytest.approx(HOME.alt_m), 0, 0)
    assert math.isnan(hud.airspeed)


def test_vfr_hud_and_odometry_follow_the_velocity_in_the_frames_they_name():
    b = offboard_hover(2.0)
    yaw = math.radians(90.0)   # facing east: north is to the body's left
    north = mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, 0b100111000111, 0, 0, 0, 1.5, 0.0, -0.4, 0, 0, 0, yaw, 0)
    b.run(6.0, each=lambda: b.send(north))
    lpos, hud, odo = latest(b, "LOCAL_POSITION_NED"), requested(b, "VFR_HUD"), requested(b, "ODOMETRY")
    assert lpos.vx == pytest.approx(1.5, abs=0.02) and lpos.vz == pytest.approx(-0.4, abs=0.02)
    assert hud.groundspeed == pytest.approx(math.hypot(lpos.vx, lpos.vy), abs=0.02)
    assert hud.climb == pytest.approx(-lpos.vz, abs=0.02)
    assert hud.heading == 90   # whole degrees
    assert hud.alt == pytest.approx(HOME.alt_m - lpos.z, abs=0.02)
    # armed and flying: the rotors' thrust share, at least what carries the weight
    af = b.fleet.airframe
    assert 100.0 * af.mass_kg * G / (4 * af.kf_n_s2 * af.motor_max_rad_s ** 2) - 1 <= hud.throttle < 100
    # the body velocity of a vehicle flying north facing east: (forward, right, down) = (0, -1.5, -0.4)
    assert (odo.vx, odo.vy, odo.vz) == pytest.approx((0.0, -1.5, -0.4), abs=0.03)


def test_with_the_sensor_model_on_ground_truth_stays_the_truth_gps_is_the_sensors_draw_odometry_the_estimate():
    b = Bench(SIM_SENS_PRESET=2, SIM_SENS_SEED=7)
    b.run(0.3)
    out, row = b.fleet.out[0], b.fleet.row[0]
    hil, gps, odo, alt, imu = (requested(b, name) for name in
                               ("HIL_STATE_QUATERNION", "GPS_RAW_INT", "ODOMETRY", "ALTITUDE", "SCALED_IMU"))
    p = out[OUT["pos_ned_m"]]
    lat, lon, alt_m = geodesy.ned_to_geodetic(p, HOME)
    assert (hil.lat, hil.lon, hil.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt_m * 1e3))
    # GPS_RAW_INT: the measurement the sensor model hands the estimator at that step (the kernel's function)
    sens = sensors.sensors_of(row, int(row[ROW.noise_index]))
    sens = sens._replace(key=np.uint64(sens.key))   # numba would type a Python int key as int64 (another stream)
    step = round(out[OUT.time_s] * row[ROW.CTL_RATE_HZ])
    z_p, _ = sensors.external(sens, step, tuple(p), tuple(out[OUT["quat"]]))
    z_lat, z_lon, z_alt = geodesy.ned_to_geodetic(np.array(z_p), HOME)
    assert (gps.lat, gps.lon, gps.alt) == (round(z_lat * 1e7), round(z_lon * 1e7), round(z_alt * 1e3))
    assert abs(gps.alt - hil.alt) >= 1 or abs(gps.lat - hil.lat) >= 1   # noise of ~7 cm a draw: not the truth
    # ODOMETRY and ALTITUDE: the estimator's, which is not the truth with the sensors on
    est = out[OUT["est_pos_ned_m"]]
    assert (odo.x, odo.y, odo.z) == pytest.approx(tuple(est), abs=1e-6)
    assert not np.allclose(est, p, atol=1e-6, rtol=0)
    assert alt.altitude_local == pytest.approx(-est[2], abs=1e-5)
    # SCALED_IMU's gyroscope: the sensor model's reading (bias and noise), in mrad/s
    gyro = out[OUT["est_omega_frd_rad_s"]]
    assert (imu.xgyro, imu.ygyro, imu.zgyro) == tuple(int(round(w * 1e3)) for w in gyro)
    assert np.abs(gyro).max() > 1e-3   # the turn-on bias of ~9 mrad/s shows


def test_set_message_interval_streams_ground_truth_at_the_rate_asked_by_the_vehicles_clock():
    b = Bench()
    for rate_hz in (200.0, 1000.0):
        ask(b, "HIL_STATE_QUATERNION", rate_hz)
        b.read()
        b.inbox.clear()
        for _ in range(500):   # one control period at a time, as the server steps at x1
            b.step(1)
        stamps = np.array([m.time_usec for m in b.read() if m.get_type() == "HIL_STATE_QUATERNION"])
        assert len(stamps) == pytest.approx(0.5 * rate_hz, abs=1)
        # (the first at once, at the request's step; then on the interval's grid from time 0)
        assert np.all(np.diff(stamps[1:]) == round(1e6 / rate_hz)) and stamps[1] % round(1e6 / rate_hz) == 0
    ack, _ = b.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_HIL_STATE_QUATERNION, -1)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    b.read()
    b.run(0.2)
    assert not [m for m in b.read() if m.get_type() == "HIL_STATE_QUATERNION"]


def test_the_headless_log_leaves_the_px4_streams_out_and_a_network_link_streams_what_px4_does():
    assert all(T.DEFAULT_RATE_HZ[name] == 0.0 for name in T.PX4_STREAMS)
    link = streams.link_rates_hz(1.0)
    # PX4's MAVLINK_MODE_NORMAL (mavlink_main.cpp): ALTITUDE 1 Hz, GPS_RAW_INT 1 Hz, VFR_HUD 4 Hz (here 5 Hz:
    # on the logic's 50 Hz grid, LOGIC_PERIOD_S)
    assert (link["ALTITUDE"], link["GPS_RAW_INT"], link["VFR_HUD"]) == (1.0, 1.0, 5.0)
    for name in streams.LINK_PX4_HZ:
        periods = (1.0 / link[name]) / streams.LOGIC_PERIOD_S
        assert periods == pytest.approx(round(periods))
    assert link["HIL_STATE_QUATERNION"] == link["ODOMETRY"] == link["SCALED_IMU"] == 0.0


def test_the_ground_holds_only_a_vehicle_pressed_into_it():
    a = np.array([[0.3, -0.2, 2.0], [0.3, -0.2, -0.5], [0.3, -0.2, 2.0], [0.0, 0.0, 0.0]])
    on_ground = np.array([1.0, 1.0, 0.0, 1.0])
    held = T.held_acceleration_ned(a, on_ground)
    np.testing.assert_array_equal(held[0], 0.0)    # pressed down: the contact cancels all of it
    np.testing.assert_array_equal(held[1], a[1])   # pulled up: it lifts off with the free acceleration
    np.testing.assert_array_equal(held[2], a[2])   # in the air: free
    np.testing.assert_array_equal(held[3], 0.0)


def test_a_swarms_gps_rows_each_carry_their_own_vehicles_sensor_draw():
    """GPS_RAW_INT of rows of two vehicles framed in one pass (a swarm), each with its own sensor values:
    each as its one-row message with those values, and the sensor-off vehicle at the truth."""
    benches = [Bench(SIM_SENS_PRESET=2, SIM_SENS_SEED=3), Bench()]
    for b in benches:
        b.run(0.1)
    rows = np.stack([b.fleet.out[0] for b in benches])
    values = [b.autopilot.gnss_values() for b in benches]
    assert values[0]["gnss_sigma_m"] > 0.0 == values[1]["gnss_sigma_m"]
    context = be.RowContext.of_vehicles([be.RowContext(HOME, armed=False, custom_mode=0, system_status=0, values=v)
                                         for v in values])
    link = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    packed = be.pack(rows, [be.Job(link, k, ("GPS_RAW_INT",)) for k in range(2)], context)
    ref = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    for k in range(2):
        want = T.gps_raw_int(rows[k], round(rows[k][OUT.time_s] * 1e6), HOME, values[k]).pack(ref)
        ref.seq += 1
        assert packed.packets[k] == [want]
    truth = T.gps_raw_int(rows[1], 0, HOME)
    (got,) = mavlink.MAVLink(None).parse_buffer(packed.packets[1][0])
    assert (got.lat, got.lon, got.alt) == (truth.lat, truth.lon, truth.alt)
