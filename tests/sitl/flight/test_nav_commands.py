"""Go to (DO_REPOSITION), orbit (DO_ORBIT), speed and heading commands on the simulated vehicle:
where it goes, how fast, where it looks, what it refuses."""

import math

import numpy as np
import pytest
from mission_support import HOME, fly, lat_e7, lon_e7
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl.base import math3d as m3
from tiltsitl.mavlink import modes

pytestmark = pytest.mark.slow(60)  # about 60 s on an idle machine: started early in a parallel run

C = mavlink
REL_INT = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan


def hovering(**params):
    b = Bench(**params)
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(C.MAV_CMD_NAV_TAKEOFF)
    fly(b, 10.0, until=lambda b: b.vehicle.mode == modes.HOLD and b.fleet.t > 1.0)
    return b


def command_int(b, command, p1, p2, p3, p4, north, east, height, frame=REL_INT):
    """COMMAND_INT at ``height`` above home: z above mean sea level whatever the frame (PX4's reading)."""
    msg = C.MAVLink_command_int_message(1, 1, frame, command, 0, 0, p1, p2, p3, p4, lat_e7(north), lon_e7(east),
                                        HOME.alt_m + height)
    (ack,) = [m for m in b.send(msg) if m.get_type() == "COMMAND_ACK"]
    return ack.result


def yaw_deg(row):
    return math.degrees(m3.euler_from_quat(row[4])[2])


def test_reposition_flies_there_at_the_speed_asked_and_holds_with_the_yaw():
    b = hovering()
    yaw = math.radians(45.0)   # PX4 and MAVSDK: radians in param4
    assert command_int(b, C.MAV_CMD_DO_REPOSITION, 1.5, 0, 0, yaw, 6.0, -3.0, 4.0) == C.MAV_RESULT_ACCEPTED
    assert b.vehicle.mode == modes.HOLD
    rows = fly(b, 20.0, until=lambda b: b.fleet.t > 18.0)
    assert np.allclose(b.pos_ned_m, [6.0, -3.0, -4.0], atol=0.05)
    assert max(math.hypot(r[3][0], r[3][1]) for r in rows) <= 1.5 * 1.05
    assert abs(yaw_deg(rows[-1]) - 45.0) < 1.0
    # COMMAND_LONG, AMSL altitude, latitude and longitude NaN: only the height changes
    ack, _ = b.command(C.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, NAN, NAN, HOME.alt_m + 2.0)
    assert ack.result == C.MAV_RESULT_ACCEPTED
    b.run(8.0)
    assert np.allclose(b.pos_ned_m, [6.0, -3.0, -2.0], atol=0.05)


def test_reposition_refused_beyond_the_fence_or_on_the_ground():
    b = hovering(GF_MAX_HOR_DIST=100.0)   # a fence (PX4's default: none)
    assert command_int(b, C.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 150.0, 0.0, 3.0) == C.MAV_RESULT_DENIED
    assert "GF_MAX_HOR_DIST" in b.texts()[-1]
    assert command_int(b, C.MAV_CMD_DO_REPOSITION, math.inf, 0, 0, NAN, 1.0, 0.0, 3.0) == C.MAV_RESULT_DENIED
    assert "speed inf" in b.texts()[-1]   # a finite one above MPC_XY_VEL_MAX is flown at it (test_px4_checks.py)
    ground = Bench()
    ground.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert command_int(ground, C.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 1.0, 0.0, 3.0) \
        == C.MAV_RESULT_TEMPORARILY_REJECTED


def test_orbit_circles_the_centre_facing_it_for_the_turns_asked_then_holds():
    b = hovering()
    radius, speed = 3.0, 1.5
    assert command_int(b, C.MAV_CMD_DO_ORBIT, radius, speed, 0, 1, 0.0, 0.0, 2.5) == C.MAV_RESULT_ACCEPTED
    assert b.vehicle.mode == modes.ORBIT == modes.custom_mode(3, 1)
    rows = fly(b, 60.0, until=lambda b: b.vehicle.mode == modes.HOLD)
    assert "Orbit complete, holding" in b.texts()
    circling = rows[len(rows) // 3:]
    r = [math.hypot(x[2][0], x[2][1]) for x in circling]
    assert abs(min(r) - radius) < 0.1 and abs(max(r) - radius) < 0.1
    for x in circling[::100]:   # the front to the centre (param3 0)
        towards = math.degrees(math.atan2(-x[2][1], -x[2][0]))
        assert abs(math.remainder(yaw_deg(x) - towards, 360.0)) < 2.0
    bearing = np.unwrap([math.atan2(x[2][1], x[2][0]) for x in circling])
    assert bearing[-1] > bearing[0]                                  # positive speed: clockwise from above
    angular = np.diff(bearing) / np.diff([x[0] for x in circling])
    assert abs(np.median(angular) - speed / radius) < 0.02


def test_orbit_refusals():
    b = hovering(GF_MAX_HOR_DIST=100.0)
    assert command_int(b, C.MAV_CMD_DO_ORBIT, NAN, 1.0, 0, 0, 0.0, 0.0, 2.5) == C.MAV_RESULT_DENIED
    assert command_int(b, C.MAV_CMD_DO_ORBIT, 3.0, 1.0, 7, 0, 0.0, 0.0, 2.5) == C.MAV_RESULT_DENIED
    assert command_int(b, C.MAV_CMD_DO_ORBIT, 30.0, 1.0, 0, 0, 80.0, 0.0, 2.5) == C.MAV_RESULT_DENIED
    assert "leaves the fence" in b.texts()[-1]


def test_condition_yaw_and_change_speed_commands():
    b = hovering()
    ack, _ = b.command(C.MAV_CMD_CONDITION_YAW, 90.0, 0, 1, 0)
    assert ack.result == C.MAV_RESULT_ACCEPTED
    b.run(3.0)
    assert abs(math.degrees(b.vehicle.yaw_rad) - 90.0) < 1.0
    assert b.command(C.MAV_CMD_DO_CHANGE_SPEED, 1, 0.5, -1, 0)[0].result == C.MAV_RESULT_ACCEPTED
    assert command_int(b, C.MAV_CMD_DO_REPOSITION, -1, 0, 0, NAN, 4.0, 0.0, 2.5) == C.MAV_RESULT_ACCEPTED
    t0 = b.fleet.t
    rows = fly(b, 14.0, until=lambda b: b.fleet.t > t0 + 13.0)
    assert 0.45 < max(math.hypot(r[3][0], r[3][1]) for r in rows) <= 0.5 * 1.05   # the changed speed
    # PX4 takes any speed (its navigator passes it on) and flies it within MPC_XY_VEL_MAX (test_px4_checks.py)
    assert b.command(C.MAV_CMD_DO_CHANGE_SPEED, 1, 50.0, -1, 0)[0].result == C.MAV_RESULT_ACCEPTED
    assert b.command(C.MAV_CMD_DO_CHANGE_SPEED, 1, math.inf, -1, 0)[0].result == C.MAV_RESULT_DENIED
    b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_OFFBOARD)
    assert b.command(C.MAV_CMD_CONDITION_YAW, 90.0, 0, 1, 0)[0].result == C.MAV_RESULT_ACCEPTED   # still HOLD


def test_orbit_yaw_behaviours_tangent_and_initial_heading_and_counter_clockwise():
    b = hovering()
    assert command_int(b, C.MAV_CMD_DO_ORBIT, 3.0, -1.5, 3, 0, 0.0, 0.0, 2.5) == C.MAV_RESULT_ACCEPTED
    rows = fly(b, 25.0, until=lambda b: b.fleet.t > 24.0)
    circling = rows[len(rows) // 2:]
    for x in circling[::100]:   # front along the tangent, flying counter-clockwise (negative speed)
        direction = math.degrees(math.atan2(x[3][1], x[3][0]))
        assert abs(math.remainder(yaw_deg(x) - direction, 360.0)) < 3.0
    bearing = np.unwrap([math.atan2(x[2][1], x[2][0]) for x in circling])
    assert bearing[-1] < bearing[0]
    heading = yaw_deg(rows[-1])
    # a negative radius turns the direction, as PX4's FlightTaskOrbit: with a negative speed, clockwise
    assert command_int(b, C.MAV_CMD_DO_ORBIT, -3.0, -1.5, 1, 0, 0.0, 0.0, 2.5) == C.MAV_RESULT_ACCEPTED
    rows = fly(b, 15.0, until=lambda b: b.fleet.t > 38.0)
    assert max(abs(math.remainder(yaw_deg(x) - heading, 360.0)) for x in rows[len(rows) // 2:]) < 1.0
    bearing = np.unwrap([math.atan2(x[2][1], x[2][0]) for x in rows[len(rows) // 2:]])
    assert bearing[-1] > bearing[0]
