"""AUTO.MISSION and AUTO.RTL flown by the simulated vehicle (no sockets): items in order and reached,
ROI pointing in 3-D within the tilt limit, an attitude held along a leg, DO_JUMP, CONDITION_YAW,
DO_CHANGE_SPEED, pause and continue, RTL's climb and its landing at home or at the nearest rally
point, and the refusals of the modes."""

import math

import numpy as np
import pytest
from mission_support import ACCEPTED, Client, do, fly, item, numbered, reached, start
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl.base import math3d as m3
from tiltsitl.mavlink import modes

pytestmark = pytest.mark.slow(40)  # about 40 s on an idle machine: started early in a parallel run

C = mavlink


def last_of(rows, current, seconds):
    """The samples of the last ``seconds`` while item ``current`` was being flown."""
    t_end = max(r[0] for r in rows if r[1] == current)
    return [r for r in rows if r[1] == current and r[0] > t_end - seconds]


def x_axis(q):
    return m3.rotation_matrix(np.asarray(q)) @ np.array([1.0, 0.0, 0.0])


def angle_deg(u, v):
    return math.degrees(math.acos(max(-1.0, min(1.0, float(np.dot(u, v) / np.linalg.norm(u) / np.linalg.norm(v))))))


def test_takeoff_waypoint_with_hold_and_yaw_then_land_from_the_ground():
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=3.0), item(1, north=4.0, z=3.0, p=(2.0, 0.3, 0.0, 90.0)),
               item(2, C.MAV_CMD_NAV_LAND, north=4.0, z=0.0)])
    rows = fly(b, 60.0)
    assert reached(b) == [0, 1, 2]
    assert "Mission complete: landed, disarmed after 2 s (COM_DISARM_LAND)" in b.texts()
    assert np.allclose(rows[-1][2], [4.0, 0.0, 0.0], atol=0.05)
    hold = last_of(rows, 1, 2.0)                         # the 2 s hold at the waypoint
    assert all(np.linalg.norm(r[2] - [4.0, 0.0, -3.0]) < 0.3 for r in hold)
    assert abs(math.degrees(m3.euler_from_quat(hold[-1][4])[2]) - 90.0) < 1.0
    speeds = [math.hypot(r[3][0], r[3][1]) for r in rows]
    assert max(speeds) <= b.store.get("MPC_XY_CRUISE") * 1.05
    assert not any(r[5] for r in rows if r[2][2] < -0.05)   # the smooth path never saturates an actuator in the air
    current = [m for m in b.inbox if m.get_type() == "MISSION_CURRENT"][-1]
    assert current.mission_state == C.MISSION_STATE_COMPLETE


def test_roi_points_the_body_x_axis_in_3d_within_the_tilt_limit_and_an_attitude_is_held_along_a_leg():
    up20 = 10.0 * math.tan(math.radians(20.0))
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=3.0),
               item(1, C.MAV_CMD_DO_SET_ROI_LOCATION, north=10.0, east=0.0, z=3.0 + up20),   # 20 deg up
               item(2, north=0.0, z=3.0, p=(5.0, 0.0, 0.0, math.nan)),   # 5 s to turn, then 1 s looked at
               item(3, C.MAV_CMD_DO_SET_ROI_LOCATION, north=-5.0, east=-5.0, z=3.0 + 5.0 * math.sqrt(2)),  # 45 up
               item(4, north=0.0, z=3.0, p=(5.0, 0.0, 0.0, math.nan)),
               do(5, C.MAV_CMD_DO_SET_ROI_NONE),
               do(6, C.MAV_CMD_USER_2, 10.0, 15.0),
               item(7, north=3.0, z=3.0, p=(2.0, 0.0, 0.0, 0.0)),
               do(8, C.MAV_CMD_USER_2, 0.0, 0.0),
               item(9, north=3.0, z=3.0, p=(4.0, 0.0, 0.0, 0.0))])
    rows = fly(b, 80.0, until=lambda b: b.vehicle.auto.mission.state == C.MISSION_STATE_COMPLETE)
    roi = np.array([10.0, 0.0, -3.0 - up20])
    for r in last_of(rows, 2, 1.0):
        assert angle_deg(x_axis(r[4]), roi - r[2]) < 1.0
    limit = b.store.get("MIS_TILT_MAX")
    roi = np.array([-5.0, -5.0, -3.0 - 5.0 * math.sqrt(2)])
    for r in last_of(rows, 4, 1.0):                      # 45 deg up is beyond MIS_TILT_MAX: pitch at the limit
        roll, pitch, yaw = np.degrees(m3.euler_from_quat(r[4]))
        towards = math.degrees(math.atan2(roi[1] - r[2][1], roi[0] - r[2][0]))
        assert abs(pitch - limit) < 1.0 and abs(yaw - towards) < 1.0 and abs(roll) < 1.0
    leg = [r for r in rows if r[1] == 7]
    late = leg[len(leg) // 2:]
    for r in late:
        roll, pitch, _ = np.degrees(m3.euler_from_quat(r[4]))
        assert abs(roll - 10.0) < 1.0 and abs(pitch - 15.0) < 1.0
    assert np.linalg.norm(late[-1][2] - [3.0, 0.0, -3.0]) < 0.3   # the position held while tilted
    for r in last_of(rows, 9, 1.0):
        assert abs(np.degrees(m3.euler_from_quat(r[4]))[:2]).max() < 1.0   # level again


def test_do_jump_condition_yaw_and_change_speed():
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0),
               item(1, north=1.0, z=2.0),
               item(2, north=0.0, z=2.0),
               do(3, C.MAV_CMD_DO_JUMP, 1, 2),                 # 1, 2 again twice more
               do(4, C.MAV_CMD_CONDITION_YAW, 60.0, 0.0, 1.0, 0.0),
               do(5, C.MAV_CMD_DO_CHANGE_SPEED, 1, 1.0, -1, 0),
               item(6, north=8.0, z=2.0),
               item(7, C.MAV_CMD_NAV_LAND, north=8.0, z=0.0)])
    rows = fly(b, 120.0)
    assert reached(b) == [0, 1, 2, 1, 2, 1, 2, 3, 4, 5, 6, 7]
    yaw_done = next(r for r in rows if r[1] > 4)         # CONDITION_YAW done: within MIS_YAW_ERR of 60 deg
    assert abs(math.degrees(m3.euler_from_quat(yaw_done[4])[2]) - 60.0) < b.store.get("MIS_YAW_ERR")
    assert abs(math.degrees(m3.euler_from_quat(last_of(rows, 6, 0.5)[-1][4])[2]) - 60.0) < 1.0
    leg = [math.hypot(r[3][0], r[3][1]) for r in rows if r[1] == 6]
    assert 0.9 < max(leg) <= 1.02                        # the leg at the changed speed, 1 m/s


def test_pause_holds_where_it_is_and_continue_goes_on():
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0), item(1, north=10.0, z=2.0),
               item(2, C.MAV_CMD_NAV_LAND, north=10.0, z=0.0)])
    fly(b, 30.0, until=lambda b: b.pos_ned_m[0] > 3.0)
    assert b.command(C.MAV_CMD_DO_PAUSE_CONTINUE, 0)[0].result == ACCEPTED
    assert b.vehicle.mode == modes.HOLD
    b.run(3.0)
    paused = b.pos_ned_m.copy()
    b.run(2.0)
    assert np.linalg.norm(b.pos_ned_m - paused) < 0.05 and 3.0 < paused[0] < 7.0
    state = [m for m in b.read() if m.get_type() == "MISSION_CURRENT"][-1]
    assert (state.seq, state.mission_state, state.mission_mode) == (1, C.MISSION_STATE_PAUSED, 0)
    assert b.command(C.MAV_CMD_DO_PAUSE_CONTINUE, 1)[0].result == ACCEPTED
    fly(b, 60.0)
    assert np.allclose(b.pos_ned_m, [10.0, 0.0, 0.0], atol=0.05) and reached(b) == [0, 1, 2]


@pytest.mark.parametrize("rally", [False, True])
def test_rtl_climbs_to_the_return_altitude_returns_and_lands_at_home_or_the_nearest_rally_point(rally):
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0), item(1, north=12.0, east=4.0, z=2.0),
               item(2, C.MAV_CMD_NAV_LOITER_UNLIM, north=12.0, east=4.0, z=2.0)], RTL_RETURN_ALT=6.0)
    if rally:
        points = [item(0, C.MAV_CMD_NAV_RALLY_POINT, 3.0, 3.0, 0.0, mission_type=2),
                  item(1, C.MAV_CMD_NAV_RALLY_POINT, 30.0, -30.0, 0.0, mission_type=2)]
        assert Client(b).upload(points, 2)[0].type == C.MAV_MISSION_ACCEPTED
    fly(b, 40.0, until=lambda b: b.vehicle.auto.mission.current == 2 and b.fleet.t > 20.0)
    assert b.command(C.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0].result == ACCEPTED
    assert b.vehicle.mode == modes.RTL
    rows = fly(b, 90.0)
    heights = [-r[2][2] for r in rows]
    assert abs(max(heights) - 6.0) < 0.1                # up to RTL_RETURN_ALT before returning
    top = next(r for r in rows if -r[2][2] > 5.9)
    assert math.dist(top[2][:2], (12.0, 4.0)) < 0.2      # the climb happens where it was
    dest = (3.0, 3.0) if rally else (0.0, 0.0)
    assert math.dist(b.pos_ned_m[:2], dest) < 0.1 and abs(b.pos_ned_m[2]) < 0.01
    assert "Return complete: landed, disarmed after 2 s (COM_DISARM_LAND)" in b.texts()


def test_rtl_near_home_returns_at_its_height():
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0), item(1, C.MAV_CMD_NAV_LOITER_UNLIM, north=2.0, z=2.0)])
    fly(b, 30.0, until=lambda b: b.vehicle.auto.mission.current == 1 and b.fleet.t > 8.0)
    assert b.command(C.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0].result == ACCEPTED
    rows = fly(b, 60.0)
    assert max(-r[2][2] for r in rows) < 2.1             # within RTL_MIN_DIST: no climb


def test_mission_and_rtl_modes_refused_when_they_cannot_run_and_mission_start_command():
    b = Bench()
    ack, _ = b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_MISSION)
    assert ack.result == C.MAV_RESULT_DENIED and "no mission" in b.texts()[-1]
    ack, _ = b.command(C.MAV_CMD_NAV_RETURN_TO_LAUNCH)
    assert ack.result == C.MAV_RESULT_TEMPORARILY_REJECTED and "not armed" in b.texts()[-1]
    Client(b).upload(numbered([item(0, C.MAV_CMD_NAV_TAKEOFF, z=2.0), item(1, north=2.0, z=2.0),
                               item(2, C.MAV_CMD_NAV_LAND, north=2.0, z=0.0)]))
    assert b.command(C.MAV_CMD_MISSION_START, 5)[0].result == C.MAV_RESULT_DENIED
    assert b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == ACCEPTED
    assert b.command(C.MAV_CMD_MISSION_START, 0)[0].result == ACCEPTED
    assert b.vehicle.mode == modes.MISSION
    fly(b, 40.0)
    assert reached(b) == [0, 1, 2]


def test_a_mission_started_on_the_ground_without_takeoff_climbs_first_and_local_ned_items_fly():
    local = C.MAV_FRAME_LOCAL_NED
    b = start([item(0, x=20000, y=10000, z=-3.0, frame=local),      # 2 m north, 1 m east, 3 m up
               item(1, C.MAV_CMD_NAV_LAND, x=20000, y=10000, z=0.0, frame=local)])
    rows = fly(b, 40.0)
    first = rows[: len(rows) // 8]
    assert all(math.hypot(r[2][0], r[2][1]) < 0.05 for r in first if -r[2][2] < b.store.get("MIS_TAKEOFF_ALT") - 0.3)
    assert np.allclose(b.pos_ned_m, [2.0, 1.0, 0.0], atol=0.05)


def test_waypoints_without_hold_are_flown_through_and_a_hold_still_stops():
    """Four collinear waypoints 8 m apart (hold 0): the ground speed between the first and the last stays
    above 90 % of MPC_XY_CRUISE; a hold time at the third stops it there (speed under 0.05 m/s).
    NAV_ACC_RAD 2 m (PX4's default is 10 m): the next leg starts once the vehicle is that close to its
    reference, and at 2 m/s it trails the reference by more than the 0.5 m default. MPC_XY_CRUISE 2 m/s, not
    PX4's 5: legs of 8 m, long enough to cruise."""
    line = [item(0, C.MAV_CMD_NAV_TAKEOFF, z=3.0)] + [item(i + 1, north=8.0 * i, z=3.0) for i in range(4)]
    b = start(line, NAV_ACC_RAD=2.0, MPC_XY_CRUISE=2.0)
    rows = fly(b, 60.0, until=lambda b: b.vehicle.auto.mission.state == C.MISSION_STATE_COMPLETE)
    assert reached(b) == [0, 1, 2, 3, 4]
    cruise = b.store.get("MPC_XY_CRUISE")
    between = [math.hypot(r[3][0], r[3][1]) for r in rows if 2.0 < r[2][0] < 22.0]
    assert min(between) > 0.9 * cruise and max(between) < 1.05 * cruise
    stop = [item(0, C.MAV_CMD_NAV_TAKEOFF, z=3.0), item(1, north=0.0, z=3.0), item(2, north=8.0, z=3.0),
            item(3, north=16.0, z=3.0, p=(1.0, 0.0, 0.0, math.nan)), item(4, north=24.0, z=3.0)]
    b = start(stop, NAV_ACC_RAD=2.0, MPC_XY_CRUISE=2.0)
    rows = fly(b, 60.0, until=lambda b: b.vehicle.auto.mission.state == C.MISSION_STATE_COMPLETE)
    near_third = [math.hypot(r[3][0], r[3][1]) for r in rows if abs(r[2][0] - 16.0) < 0.5]
    assert min(near_third) < 0.05
