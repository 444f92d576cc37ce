"""Upload checks as PX4 makes them and limits applied in flight: a fence polygon's vertex count rounded as
PX4 reads it ((uint16_t)(param1 + 0.5f): 2.5 is 3, 2.4 is 2 and refused), DO_JUMP's counts truncated as
PX4's C conversion stores them, a fence circle of radius 0 stored (it contains no place: an inclusion
one leaves nowhere to fly, an exclusion one forbids nothing), a DO_CHANGE_SPEED above MPC_XY_VEL_MAX
taken and flown at MPC_XY_VEL_MAX. Logic on the Bench; over UDP MAVSDK's MissionRaw uploads and the
ground speed is read from LOCAL_POSITION_NED by pymavlink."""

import asyncio
import math
import time

import pytest
from mission_support import Client, do, fly, item, lat_e7, lon_e7, numbered, reached, start
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port

pytestmark = pytest.mark.slow(25)  # about 25 s on an idle machine: started early in a parallel run

C = mavlink
NAN = math.nan
ACCEPTED = C.MAV_MISSION_ACCEPTED
POLYGON = C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
CORNERS = [(-5.0, -5.0), (20.0, -5.0), (-5.0, 20.0)]   # a triangle about home, NED metres


def triangle(count, counts=None):
    counts = counts or [count] * 3
    return numbered([item(0, POLYGON, n, e, 0.0, (c, 0, 0, 0), C.MAV_FRAME_GLOBAL_INT, 1)
                     for (n, e), c in zip(CORNERS, counts)])


def fence_then_waypoint(b, fence, north, east):
    """Upload ``fence``; then the result of a mission with one waypoint at (north, east)."""
    gcs = Client(b)
    ack, _ = gcs.upload(fence, 1)
    assert ack.type == ACCEPTED, b.texts()[-2:]
    b.run(1.1)   # past the STATUSTEXT flood limit, so that each refusal is said
    return gcs.upload([item(0, north=north, east=east)])[0].type


@pytest.mark.parametrize("count", [2.5, 3.4999])
def test_a_vertex_count_that_rounds_to_3_makes_a_triangle(count):
    b = Bench()
    assert fence_then_waypoint(b, triangle(count), 10.0, 3.0) == ACCEPTED        # inside the triangle
    assert fence_then_waypoint(b, triangle(count), 15.0, 15.0) == C.MAV_MISSION_INVALID_PARAM5_X   # outside
    assert "outside inclusion polygon 1" in b.texts()[-1]
    assert len(b.vehicle.auto.zones.polygons[0][1]) == 3


@pytest.mark.parametrize("counts, result, words", [
    ([2.4] * 3, C.MAV_MISSION_INVALID_PARAM1, "(rounded: 2)"),
    ([NAN] * 3, C.MAV_MISSION_INVALID_PARAM1, "(rounded: None)"),
    ([3.5] * 3, C.MAV_MISSION_INVALID_PARAM1, "within the 3 items"),         # 4 vertices, 3 items
    ([3, 3, 4], C.MAV_MISSION_INVALID_PARAM1, "vertex count of 4"),
])
def test_vertex_counts_px4_refuses_keep_the_old_fence(counts, result, words):
    b = Bench()
    gcs = Client(b)
    assert gcs.upload(triangle(3), 1)[0].type == ACCEPTED
    ack, _ = gcs.upload(triangle(None, counts), 1)
    assert ack.type == result and words in b.texts()[-1]
    assert len(gcs.download(1)[1]) == 3


def circle(command, north=6.0, radius=0.0):
    return item(0, command, north, 0.0, 0.0, (radius, 0, 0, 0), C.MAV_FRAME_GLOBAL_INT, 1)


def test_zero_radius_circles_are_stored_and_contain_no_place():
    b = Bench()
    exclusion = [circle(C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION)]
    assert fence_then_waypoint(b, exclusion, 6.0, 0.0) == ACCEPTED                # its very centre is allowed
    inclusion = [circle(C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION)]
    assert fence_then_waypoint(b, inclusion, 6.0, 0.0) == C.MAV_MISSION_INVALID_PARAM5_X   # nowhere is inside
    assert "outside inclusion circle 1" in b.texts()[-1]
    _, back = Client(b).download(1)
    assert back[0].param1 == 0.0 and back[0].command == C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION


def test_a_fence_zone_far_from_home_is_stored_as_px4_stores_it_and_a_waypoint_there_is_still_refused():
    """MAVSDK's geofence example puts a circle at 0 deg, 0 deg (5000 km from PX4 SITL's home): PX4 checks no
    distance of a fence item. A mission's place stays within the local frame's reach."""
    b = Bench()
    far_north_m = -5.27e6   # about 0 deg latitude from home's 47.4 deg
    exclusion = [circle(C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, north=far_north_m, radius=50.0)]
    assert fence_then_waypoint(b, exclusion, 6.0, 0.0) == ACCEPTED   # far away: it excludes nothing near home
    assert Client(b).download(1)[1][0].param1 == 50.0
    assert Client(b).upload([item(0, north=far_north_m, east=0.0)])[0].type == C.MAV_MISSION_INVALID_PARAM5_X
    assert "m from home, beyond" in b.texts()[-1]


def test_do_jump_counts_are_truncated_as_px4_stores_them():
    """Target 1.7 is item 1, repeats 1.9 is once more (PX4: do_jump_mission_index, do_jump_repeat_count)."""
    b = start([item(0, C.MAV_CMD_NAV_TAKEOFF, z=1.5),
               item(1, north=0.5, z=1.5),
               do(2, C.MAV_CMD_DO_JUMP, 1.7, 1.9),
               item(3, C.MAV_CMD_NAV_LAND, north=0.5, z=0.0)])
    fly(b, 60.0)
    assert reached(b) == [0, 1, 1, 2, 3]   # a jump taken is not reached; the last pass is


# --- over UDP: MAVSDK's MissionRaw, and the speed flown ----------------------------------------------------

SPEED = "4"
LEG_M = 40.0
FAST_M_S = 10.0   # the issue's DO_CHANGE_SPEED, above MPC_XY_VEL_MAX (set to 5 m/s here; PX4's default is 12)
VEL_MAX_M_S = 5.0
DELAY_S = 12.0    # s of simulation: MAVSDK leaves and pymavlink listens before the leg starts


def raw(seq, command, frame, params=(0.0, 0.0, 0.0, 0.0), north=0.0, east=0.0, z=0.0, mission_type=0):
    from mavsdk.asyncio.plugins.mission_raw import MissionItem  # noqa: PLC0415 - the client of this test
    x, y = (0, 0) if frame == C.MAV_FRAME_MISSION else (lat_e7(north), lon_e7(east))
    return MissionItem(seq, frame, command, 1 if seq == 0 else 0, 1, *params, x, y, z, mission_type)


async def start_fast_leg(sdk_port):
    """MAVSDK's MissionRaw uploads a fence (a "2.5"-vertex triangle, a zero-radius exclusion circle on the
    path) and a mission whose DO_CHANGE_SPEED asks FAST_M_S, with a DO_SET_ACTUATOR and a closing
    COMPONENT_ARM_DISARM; arms and starts it, then leaves (NAV_DLL_ACT 0: the mission goes on without a
    ground station)."""
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: PLC0415
    from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: PLC0415
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: PLC0415
    rel, mis = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_FRAME_MISSION
    async with Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION)) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{sdk_port}")
        system = await sdk.first_autopilot(timeout_s=15.0)
        mission_raw, action = MissionRawAsync(system), ActionAsync(system)
        fence = [raw(k, POLYGON, rel, (2.5, 0, 0, 0), n, e, mission_type=1)
                 for k, (n, e) in enumerate([(-10.0, -10.0), (90.0, -10.0), (-10.0, 90.0)])]
        fence.append(raw(3, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, rel, (0.0, 0, 0, 0), LEG_M / 2, 0.0,
                         mission_type=1))
        await mission_raw.upload_geofence(fence)                                   # raises unless ACCEPTED
        await mission_raw.upload_mission([
            raw(0, C.MAV_CMD_NAV_TAKEOFF, rel, (0, 0, 0, NAN), z=3.0),
            raw(1, C.MAV_CMD_NAV_DELAY, mis, (DELAY_S, -1, -1, -1)),                # time to hand over to pymavlink
            raw(2, C.MAV_CMD_DO_CHANGE_SPEED, mis, (1.0, FAST_M_S, -1.0, 0.0)),
            raw(3, C.MAV_CMD_DO_SET_ACTUATOR, mis, (0.6, NAN, NAN, NAN)),        # output 9 (PWM_MAIN_FUNC9 301)
            raw(4, C.MAV_CMD_NAV_WAYPOINT, rel, (0, 0, 0, NAN), north=LEG_M, z=3.0),   # through the r = 0 circle
            raw(5, C.MAV_CMD_NAV_LAND, rel, (0, 0, 0, NAN), north=LEG_M, z=0.0),
            raw(6, C.MAV_CMD_COMPONENT_ARM_DISARM, mis, (0.0, 0, 0, 0))])             # disarms once down
        await action.arm()
        await mission_raw.start_mission()


def leg_samples(gcs, timeout_s):
    """(time_boot_ms, north, ground speed) of LOCAL_POSITION_NED until the vehicle is at the leg's end, and
    the last output 9 PWM of SERVO_OUTPUT_RAW seen."""
    samples, servo9 = [], None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and not (samples and samples[-1][1] > LEG_M - 0.5):
        m = gcs.pump(0.05)
        if m is not None and m.get_type() == "LOCAL_POSITION_NED":
            samples.append((m.time_boot_ms, m.x, math.hypot(m.vx, m.vy)))
        elif m is not None and m.get_type() == "SERVO_OUTPUT_RAW":
            servo9 = m.servo9_raw
    return samples, servo9


def disarmed(m):
    return m.get_srcComponent() == C.MAV_COMP_ID_AUTOPILOT1 and not m.base_mode & C.MAV_MODE_FLAG_SAFETY_ARMED


def test_a_change_speed_above_the_limit_is_taken_and_flown_at_mpc_xy_vel_max():
    """MAVSDK's MissionRaw uploads PX4-lenient plans (start_fast_leg); pymavlink sees the leg at
    MPC_XY_VEL_MAX, the DO_SET_ACTUATOR item's output, and the COMPONENT_ARM_DISARM item disarm after landing."""
    sdk_port, gcs_port = free_udp_port(), free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{sdk_port}", "--endpoint", f"udpout:127.0.0.1:{gcs_port}",
                "--speed", SPEED, "--param", "PWM_MAIN_FUNC9=301", "--param", f"MPC_XY_VEL_MAX={VEL_MAX_M_S}") as srv:
        asyncio.run(asyncio.wait_for(start_fast_leg(sdk_port), timeout=90))
        gcs = Gcs(gcs_port)
        try:
            gcs.connect()
            speeds, servo9 = leg_samples(gcs, 90.0)
            gcs.wait("HEARTBEAT", disarmed, timeout_s=60.0)
        finally:
            gcs.close()
        console = srv.console()
    assert servo9 == 1800, servo9                                   # DO_SET_ACTUATOR 0.6: 1500 + 500 * 0.6 us
    assert "Disarmed" in console and "COM_DISARM_LAND" not in console, console[-600:]   # by the item, at once
    limit = VEL_MAX_M_S
    assert speeds and speeds[-1][1] > LEG_M - 0.5, console[-600:]
    assert speeds[0][1] < 0.2 * LEG_M, speeds[0]                  # the whole leg was seen
    top = max(s for _, _, s in speeds)
    assert limit * 0.97 < top <= limit * 1.02, top                 # at the limit, not at 10 nor at cruise
    # the vehicle's own clock: the middle of the leg at the limit, distance over time_boot_ms
    mid = [(t, x) for t, x, _ in speeds if 0.35 * LEG_M < x < 0.65 * LEG_M]
    (t0, x0), (t1, x1) = mid[0], mid[-1]
    assert (x1 - x0) / ((t1 - t0) / 1e3) == pytest.approx(limit, rel=0.03)
