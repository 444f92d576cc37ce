"""ALTCTL (PX4's altitude mode) on MANUAL_CONTROL, on the Bench: the climb and descent rates at full stick
(MPC_Z_VEL_MAX_UP / _DN; near the ground PX4's slowdown), the altitude held with the throttle centred, a
roll/pitch stick as the horizontal acceleration g tan(MPC_MAN_TILT_MAX) with the body tilted as a
multicopter's, the place not held (the speed it has it keeps), PX4's stick shaping (deadzone, expo), a
landing with zero throttle, and the loss of the sticks; then over UDP to the real server with pymavlink,
the climb rate and the hold judged by time_boot_ms."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import BY_NAME
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import sticks as S

C = mavlink


def stick(x=0, y=0, z=500, r=0):
    return C.MAVLink_manual_control_message(1, x, y, z, r, 0)


def hold_sticks(b, seconds, **axes):
    b.run(seconds, each=lambda: b.send(stick(**axes)))


def vel(b):
    return b.fleet.out[0][OUT.vel_ned_m_s:OUT.vel_ned_m_s + 3].copy()


def euler_deg(b):
    return np.degrees(m3.euler_from_quat(b.fleet.x[0][STATE["quat"]]))


HIGH_M = 12.0   # above MPC_LAND_ALT1: the sticks' full rates, no ground slowdown


def airborne(altitude_m):
    b = Bench()
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(C.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, b.autopilot.home.alt_m + altitude_m)
    b.run(altitude_m / b.store.get("MPC_TKO_SPEED") + 2.5)   # the ramp, then the loop's lag dies out
    assert abs(-b.pos_ned_m[2] - altitude_m) < 0.05
    return b


@pytest.fixture(scope="module")
def flying():
    """Airborne at HIGH_M in ALTCTL, sticks centred (one Bench for the module: each test goes on from there)."""
    b = airborne(HIGH_M)
    b.send(stick())
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_ALTCTL)[0].result == C.MAV_RESULT_ACCEPTED
    assert b.vehicle.mode == modes.ALTCTL
    hold_sticks(b, 1.0)
    return b


def test_altctl_needs_sticks():
    b = Bench()
    ack, _ = b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_ALTCTL)
    assert ack.result == C.MAV_RESULT_TEMPORARILY_REJECTED and "Altitude mode rejected" in b.texts()[-1]


@pytest.mark.slow(3)   # seconds on an idle machine: make test-slow
def test_centred_throttle_holds_and_full_stick_climbs_and_descends_at_the_px4_limits(flying):
    b = flying
    z0 = float(b.pos_ned_m[2])
    hold_sticks(b, 2.0)
    assert abs(b.pos_ned_m[2] - z0) < 0.01
    hold_sticks(b, 2.0, z=1000)                       # full throttle: MPC_Z_VEL_MAX_UP for 2 s
    hold_sticks(b, 3.0)
    climbed = z0 - b.pos_ned_m[2]
    assert abs(climbed - 2.0 * b.store.get("MPC_Z_VEL_MAX_UP")) < 0.05
    z1 = float(b.pos_ned_m[2])
    hold_sticks(b, 1.0, z=0)                          # zero throttle: MPC_Z_VEL_MAX_DN for 1 s
    hold_sticks(b, 3.0)
    assert abs(b.pos_ned_m[2] - z1 - b.store.get("MPC_Z_VEL_MAX_DN")) < 0.05
    assert np.abs(vel(b)).max() < 0.02


def test_a_pitch_stick_accelerates_at_g_tan_tilt_and_the_speed_stays_when_let_go(flying):
    b = flying
    g, tilt = b.fleet.airframe.gravity_m_s2, math.radians(b.store.get("MPC_MAN_TILT_MAX"))
    z0 = float(b.pos_ned_m[2])
    hold_sticks(b, 0.2, x=500)                        # half forward (heading north): the acceleration at once
    v0, t0 = vel(b), b.fleet.t
    hold_sticks(b, 1.0, x=500)
    acc = (vel(b) - v0) / (b.fleet.t - t0)
    assert abs(acc[0] - 0.5 * g * math.tan(tilt)) < 0.05 and abs(acc[1]) < 0.05
    hold_sticks(b, 1.5, x=500)                        # the body's tilt follows (the attitude loop's lag)
    roll, pitch, _ = euler_deg(b)
    assert abs(pitch - math.degrees(math.atan(-0.5 * math.tan(tilt)))) < 0.5 and abs(roll) < 0.5
    v1 = vel(b)
    hold_sticks(b, 2.5)                               # centred: no brake, no hold, level again
    assert abs(vel(b)[0] - v1[0]) < 0.05 and v1[0] > 1.0
    assert np.abs(euler_deg(b)[:2]).max() < 1.0
    assert abs(b.pos_ned_m[2] - z0) < 0.05            # the height held all along


def test_near_the_ground_the_rates_slow_down_and_zero_throttle_lands_and_disarms():
    b = airborne(2.5)
    b.send(stick())
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_ALTCTL)[0].result == C.MAV_RESULT_ACCEPTED
    hold_sticks(b, 2.5, z=0)                          # below MPC_LAND_ALT2: down at MPC_LAND_SPEED
    assert abs(vel(b)[2] - b.store.get("MPC_LAND_SPEED")) < 0.02
    hold_sticks(b, 6.0, z=0)
    assert not b.vehicle.armed and b.vehicle.landed
    texts = b.texts()
    assert "Landed, disarmed after 2 s (COM_DISARM_LAND)" in texts
    assert not any("saturated" in t for t in texts)   # held where it sits, not pressed into the ground


def test_ground_slowdown_is_px4s_interpolation():
    b = Bench()
    get = b.store.get
    assert S.ground_slowdown(2.0, b.store) == (get("MPC_TKO_SPEED"), get("MPC_LAND_SPEED"))
    assert S.ground_slowdown(12.0, b.store) == (get("MPC_Z_VEL_MAX_UP"), get("MPC_Z_VEL_MAX_DN"))
    mid = 0.5 * (get("MPC_LAND_ALT1") + get("MPC_LAND_ALT2"))
    up, down = S.ground_slowdown(mid, b.store)
    assert math.isclose(up, 0.5 * (get("MPC_TKO_SPEED") + get("MPC_Z_VEL_MAX_UP")))
    assert math.isclose(down, 0.5 * (get("MPC_LAND_SPEED") + get("MPC_Z_VEL_MAX_DN")))


def test_lost_sticks_switch_to_hold(flying):
    b = flying
    b.run(b.store.get("COM_RC_LOSS_T") + 0.2)
    assert b.vehicle.mode == modes.HOLD
    assert any("Manual control lost" in t for t in b.texts())
    b.run(3.0)
    assert np.abs(vel(b)).max() < 0.05                # HOLD stops and holds the place


def test_px4_stick_shaping():
    assert S.deadzone(0.05, 0.1) == 0.0 and S.deadzone(1.0, 0.1) == 1.0
    assert math.isclose(S.deadzone(-0.55, 0.1), -0.5)
    assert S.expo(1.0, 0.6) == 1.0 and math.isclose(S.expo(0.5, 0.6), 0.4 * 0.5 + 0.6 * 0.125)


@pytest.mark.parametrize("fwd, right", [(3.0, 0.0), (0.0, -2.0), (4.0, 5.0)])
def test_the_tilt_points_the_thrust_along_the_force_it_must_make(fwd, right):
    g = 9.81
    roll, pitch = S.tilt_for(fwd, right, g)
    thrust_dir = m3.rotate(np.asarray(m3.quat_from_euler(roll, pitch, 0.0)), np.array([0.0, 0.0, -1.0]))
    force = np.array([fwd, right, -g])                # m (a - g e3) in the heading frame, per kg
    np.testing.assert_allclose(thrust_dir, force / np.linalg.norm(force), atol=1e-12)


@pytest.mark.slow(8)   # seconds on an idle machine: make test-slow
def test_over_udp_pymavlink_sticks_climb_at_mpc_z_vel_max_up_and_centred_hold_by_the_vehicle_clock():
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4") as srv:
        gcs = Gcs(port)
        try:
            gcs.connect()
            throttle = [500]

            def sticks_now():
                gcs.mav.manual_control_send(1, 0, 0, throttle[0], 0, 0)

            assert gcs.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == C.MAV_RESULT_ACCEPTED
            takeoff = gcs.command(C.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, BY_NAME["SIM_HOME_ALT"].default + HIGH_M)
            assert takeoff.result == C.MAV_RESULT_ACCEPTED
            gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < 0.05 - HIGH_M, timeout_s=30)
            sticks_now()
            ack = gcs.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_ALTCTL, each=sticks_now)
            assert ack.result == C.MAV_RESULT_ACCEPTED, gcs.texts
            gcs.wait("HEARTBEAT", lambda m: m.custom_mode == modes.ALTCTL, each=sticks_now)
            v_up = BY_NAME["MPC_Z_VEL_MAX_UP"].default
            throttle[0] = 1000
            first = gcs.wait("LOCAL_POSITION_NED", lambda m: abs(m.vz + v_up) < 0.01, each=sticks_now)
            later = gcs.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= first.time_boot_ms + 1000,
                             each=sticks_now)
            rate = (first.z - later.z) / ((later.time_boot_ms - first.time_boot_ms) * 1e-3)
            assert abs(rate - v_up) < 0.02
            throttle[0] = 500
            still = gcs.wait("LOCAL_POSITION_NED", lambda m: abs(m.vz) < 0.005, each=sticks_now)
            after = gcs.wait("LOCAL_POSITION_NED", lambda m: m.time_boot_ms >= still.time_boot_ms + 2000,
                             each=sticks_now)
            assert abs(after.z - still.z) < 0.01 and after.z < -HIGH_M - 1.0, srv.console()
        finally:
            gcs.close()
