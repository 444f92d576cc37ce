"""AUTO.FOLLOW_TARGET after PX4's flight task and target estimator: the estimator's gains from FLW_TGT_RS (closed
form) and its exactness on a target at constant velocity, the second-order smoothing against a fine numerical
integration of its ODE, the orbit turning at FLW_TGT_MAX_VEL / FLW_TGT_DST, and on the Bench a flight that
ends FLW_TGT_DST behind a moving target, FLW_TGT_HT up, facing it; bad FOLLOW_TARGET refused."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl.base import math3d as m3
from tiltsitl.base.geodesy import Home, ned_to_geodetic
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight import follow_target as F

pytestmark = pytest.mark.slow(25)  # about 25 s on an idle machine: started early in a parallel run

C = mavlink
NAN3 = [math.nan] * 3


def test_gains_follow_the_responsiveness_as_px4_computes_them():
    k = F.gains(0.1)
    b = 0.1 ** (1 / 3)
    assert math.isclose(k.g_p, 0.9) and math.isclose(k.g_v, 1.0 - 0.81 * b * b)
    assert math.isclose(k.h_p, 1.5 * (1 - b) ** 2 * (1 + b)) and math.isclose(k.k_p, 0.5 * (1 - b) ** 3)
    assert F.gains(0.0) == F.gains(0.1)              # PX4 constrains FLW_TGT_RS to 0.1..1


def test_the_estimator_is_exact_for_a_target_at_constant_velocity():
    k, v = F.gains(0.3), (2.0, -1.0, 0.0)
    e = F.Estimate((5.0, 5.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))   # wrong at first
    for i in range(1, 60):                           # a position every second, predicted in between
        e = F.predict(e, 1.0)
        e = F.fuse_position(e, tuple(vi * i for vi in v), 1.0, k)
    np.testing.assert_allclose(e.pos, [vi * 59 for vi in v], atol=1e-6)
    np.testing.assert_allclose(e.vel, v, atol=1e-6)


def test_smoothing_solves_its_ode_exactly_and_tracks_a_ramp():
    x, xd, u, ud = 0.0, 0.0, 3.0, 1.5               # one axis: a target 3 m away moving at 1.5 m/s
    wn, z = F.SMOOTH_NATURAL_FREQUENCY_RAD_S, F.SMOOTH_DAMPING
    p, v = (x,) * 3, (xd,) * 3
    p, v = F.smooth(p, v, (u + ud,) * 3, (ud,) * 3, 1.0)   # the input at the step's end (t = 1 s)
    n, h = 100000, 1.0 / 100000                      # the same ODE by small explicit steps
    for i in range(n):
        ut = u + ud * i * h
        xdd = wn * wn * (ut - x) + 2 * z * wn * (ud - xd)
        x, xd = x + h * xd, xd + h * xdd
    assert abs(p[0] - x) < 1e-4 and abs(v[0] - xd) < 1e-4
    for t in range(2, 40):
        p, v = F.smooth(p, v, (u + ud * t,) * 3, (ud,) * 3, 1.0)
    assert abs(p[0] - (u + ud * 39)) < 1e-6 and abs(v[0] - ud) < 1e-6


def test_the_orbit_turns_the_short_way_at_most_at_its_rate():
    angle, rate = F.turn_orbit(math.radians(170), math.radians(-170), 5.0, 0.1)
    assert math.isclose(angle, math.radians(-170)) and rate > 0    # 20 deg across +-180, within one step
    angle, rate = F.turn_orbit(math.radians(170), math.radians(-170), 0.5, 0.1)
    assert math.isclose(angle, math.radians(170) + 0.05) and rate == 0.5   # the short way: through 180
    angle, rate = F.turn_orbit(0.0, math.pi / 2, 0.5, 0.1)
    assert math.isclose(angle, 0.05) and rate == 0.5
    n, e, d = F.follow_point((10.0, 0.0, 0.0), math.radians(180.0), 5.0, 8.0, 0)
    assert math.isclose(n, 5.0) and abs(e) < 1e-12 and d == -8.0
    n, e, d = F.follow_point((0.0, 0.0, -3.0), math.radians(90.0), 5.0, 8.0, F.ALT_MODE_TRACK_TARGET)
    assert abs(n) < 1e-12 and math.isclose(e, 5.0) and d == -11.0   # east of it, 8 m above the target


def test_the_course_needs_1_m_s_and_the_nose_points_at_the_target_beyond_1_m():
    assert F.course(0.3, (0.0, 0.9, 0.0), (0.0, 2.0, 0.0)) == 0.3          # smoothed speed below 1 m/s
    assert F.course(0.3, (0.0, 2.0, 0.0), (0.0, 0.5, 0.0)) == 0.3          # raw speed below 1 m/s
    assert math.isclose(F.course(0.3, (0.0, 2.0, 0.0), (0.0, 2.0, 0.0)), math.pi / 2)   # moving east
    assert math.isclose(F.facing((0.0, 0.0, -8.0), (-3.0, -3.0, 0.0), 0.0), math.radians(-135.0))
    assert F.facing((0.0, 0.0, -8.0), (0.5, 0.5, 0.0), 0.7) == 0.7         # within 1 m: the yaw kept


def follow_target(home, ned, vel=(0.0, 0.0, 0.0), caps=3, t_ms=0):
    lat, lon, alt = ned_to_geodetic(np.asarray(ned, dtype=float), home)
    return C.MAVLink_follow_target_message(t_ms, caps, round(float(lat) * 1e7), round(float(lon) * 1e7),
                                           float(alt), list(vel), NAN3, [1.0, 0, 0, 0], NAN3, NAN3, 0)


def test_flown_on_the_bench_it_ends_behind_a_moving_target_at_the_height_facing_it():
    b = Bench(FLW_TGT_DST=5.0)
    home = b.autopilot.home
    assert b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == C.MAV_RESULT_ACCEPTED
    b.command(C.MAV_CMD_NAV_TAKEOFF)
    b.run(3.0)
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_FOLLOW_TARGET)[0].result == \
        C.MAV_RESULT_ACCEPTED
    speed, start_n = 2.0, 10.0
    t0 = b.fleet.t
    target = lambda: (start_n + speed * (b.fleet.t - t0), 0.0, 0.0)   # noqa: E731 - north at 2 m/s, on the ground
    next_s = [t0]

    def send():                                      # 1 Hz, as MAVSDK's FollowMe sends
        if b.fleet.t >= next_s[0]:
            b.send(follow_target(home, target(), (speed, 0.0, 0.0), t_ms=round(b.fleet.t * 1e3)))
            next_s[0] += 1.0
    b.run(20.0, each=send)
    assert b.vehicle.mode == modes.FOLLOW_TARGET
    # FLW_TGT_DST behind (FLW_TGT_FA 180), FLW_TGT_HT up, and the position loop's lag v / k behind that (the
    # paper's loop feeds no velocity forward, CTL_FF_VEL 0: v_d = k (p_d - p) in steady state)
    lag = speed / b.store.get("POS_K_X")
    want = np.array(target()) + (-5.0 - lag, 0.0, -8.0)
    assert np.linalg.norm(b.pos_ned_m - want) < 0.2, (b.pos_ned_m, want)
    vel = b.fleet.out[0][OUT.vel_ned_m_s:OUT.vel_ned_m_s + 3]
    assert abs(vel[0] - speed) < 0.1 and abs(vel[1]) < 0.1
    assert abs(math.degrees(m3.euler_from_quat(b.fleet.x[0][STATE["quat"]])[2])) < 2.0   # facing north


def test_bad_follow_target_is_refused_and_follow_target_needs_arming():
    b = Bench()
    home = Home()
    bad = follow_target(home, (0.0, 0.0, 0.0))
    bad.lat = 95 * 10 ** 7
    b.send(bad)
    assert any("FOLLOW_TARGET rejected: lat/lon 95" in t for t in b.texts())
    b.send(follow_target(home, (0.0, 0.0, 0.0), caps=0))
    assert any("est_capabilities has no position" in t for t in b.texts())
    assert b.vehicle.follow.estimate is None and b.autopilot.handler_errors == 0
    ack, _ = b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_FOLLOW_TARGET)
    assert ack.result == C.MAV_RESULT_TEMPORARILY_REJECTED


def test_a_target_that_goes_silent_is_predicted_for_3_s_then_taken_as_stopped():
    b = Bench()
    b.send(follow_target(b.autopilot.home, (0.0, 0.0, 0.0), (2.0, 0.0, 0.0)))
    t0 = b.fleet.t
    e = b.vehicle.follow.update(t0 + 1.0)            # the estimator runs in any mode
    assert math.isclose(e.pos[0], 2.0) and e.vel == (2.0, 0.0, 0.0)
    e = b.vehicle.follow.update(t0 + 5.0)            # silent since t0: moved for STALE_S, then stopped
    assert math.isclose(e.pos[0], 2.0 * F.STALE_S) and e.vel == F.ZERO3 and e.acc == F.ZERO3


def test_a_target_that_would_put_it_on_the_ground_gets_px4s_emergency_ascent_instead():
    b = Bench(FLW_TGT_ALT_M=2)                       # 3D: FLW_TGT_HT above a target 8 m below home
    home = b.autopilot.home
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(C.MAV_CMD_NAV_TAKEOFF)
    b.run(3.0)
    b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_FOLLOW_TARGET)
    low = follow_target(home, (0.0, 0.0, b.store.get("FLW_TGT_HT")))
    heights = []

    def send():
        b.send(low)
        heights.append(-float(b.pos_ned_m[2]))
    b.run(10.0, each=send)
    assert b.vehicle.armed and b.vehicle.mode == modes.FOLLOW_TARGET
    assert min(heights[len(heights) // 2:]) > 0.7 and max(heights[len(heights) // 2:]) < 1.5


def test_the_follow_point_asks_no_more_speed_than_px4s_position_controller_allows():
    """k (p_d - p) (+ v_ff with CTL_FF_VEL) within MPC_XY_VEL_MAX horizontally, the feed-forward first, and
    MPC_Z_VEL_MAX_UP / _DN vertically (closed forms: the shortened error is the speed left over the gain)."""
    here = (0.0, 0.0, -2.5)
    # 31 m north and 5.5 m up at k 2: 62 m/s and 11 m/s asked; 12 m/s and 3 m/s allowed
    point, ff = F.within_speed(here, (31.0, 0.0, -8.0), (0.0, 0.0, 0.0), (2.0, 2.0), 12.0, 3.0, 1.5, False)
    assert np.allclose(point, (6.0, 0.0, -4.0)) and ff == (0.0, 0.0, 0.0)
    # with the feed-forward flown (CTL_FF_VEL): 5 m/s of it first, 7 m/s left for the error, along it
    point, _ = F.within_speed(here, (30.0, 40.0, -2.5), (5.0, 0.0, 0.0), (2.0, 2.0), 12.0, 3.0, 1.5, True)
    assert np.allclose(point, (2.1, 2.8, -2.5))
    # a feed-forward beyond the limit is cut to it; a point already within reach and a descent within the limit
    # are left alone
    _, ff = F.within_speed(here, (1.0, 0.0, -2.0), (30.0, 40.0, 1.0), (2.0, 2.0), 12.0, 3.0, 1.5, True)
    assert np.allclose(ff, (7.2, 9.6, 1.0))
    point, _ = F.within_speed(here, (1.0, 2.0, -2.2), (0.0, 0.0, 0.0), (2.0, 2.0), 12.0, 3.0, 1.5, False)
    assert np.allclose(point, (1.0, 2.0, -2.2))
    point, _ = F.within_speed(here, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (2.0, 2.0), 12.0, 3.0, 1.5, False)
    assert np.allclose(point, (0.0, 0.0, -1.75))   # 1.5 m/s down at most


def test_a_target_far_away_is_flown_to_within_mpc_xy_vel_max_without_saturating():
    """MAVSDK's follow_me example starts its target about 30 m away: PX4 flies there at its speed limit."""
    b = Bench(MPC_XY_VEL_MAX=8.0)
    home = b.autopilot.home
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(C.MAV_CMD_NAV_TAKEOFF)
    b.run(3.0)
    b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_FOLLOW_TARGET)
    top, saturated, next_s = [0.0], [0.0], [b.fleet.t]

    def send():                                      # 1 Hz, as MAVSDK's FollowMe sends
        if b.fleet.t >= next_s[0]:
            b.send(follow_target(home, (40.0, 0.0, 0.0), (0.0, 0.0, 0.0), t_ms=round(b.fleet.t * 1e3)))
            next_s[0] += 1.0
        out = b.fleet.out[0]
        top[0] = max(top[0], math.hypot(*out[OUT.vel_ned_m_s:OUT.vel_ned_m_s + 2]))
        saturated[0] = max(saturated[0], out[OUT.saturated])
    b.run(20.0, each=send)
    # near the limit, never beyond it (not k x 30 m/s); the paper's loops keep a steady lag below v_d = 8 m/s
    assert 0.75 * 8.0 < top[0] <= 8.0 * 1.02, top[0]
    assert saturated[0] == 0.0
    assert abs(b.pos_ned_m[0] - (40.0 - 8.0)) < 0.5 and abs(b.pos_ned_m[2] + 8.0) < 0.3, b.pos_ned_m
