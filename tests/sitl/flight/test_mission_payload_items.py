"""Camera, gimbal, winch and gripper items in a mission, as PX4 takes them
(src/modules/mavlink/mavlink_mission.cpp, parse_mavlink_mission_item): MAVSDK's Mission plugin writes them
for every MissionItem with a camera action or a gimbal angle (MAVSDK's own mission example does), the
vehicle stores them, gives them back on download (MAVSDK rebuilds the camera actions and gimbal angles
from the items it reads: the round trip is the client's, not ours) and passes over them in flight, with
no payload here to take them. A command PX4 does not take in a mission is still refused."""

import asyncio
import math

import pytest
from mavsdk_support import ned, session, waypoint
from pymavlink.dialects.v20 import common as C
from sitl_support import Bench, free_udp_port, until

from tiltsitl.base import geodesy
from tiltsitl.mavlink.plan_item import PlanItem
from tiltsitl.sitl.flight import plan

pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionItem, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

Cam = MissionItem.CameraAction


def payload_item(command: int) -> PlanItem:
    """A MAV_FRAME_MISSION item (no place), as MAVSDK and QGroundControl write these."""
    return PlanItem(C.MAV_FRAME_MISSION, command, (0.0, 0.0, 0.0, 0.0), 0, 0, 0.0)


def test_every_payload_item_px4_takes_is_taken_and_a_command_px4_refuses_stays_refused():
    store = Bench().store
    for command in sorted(plan.PAYLOAD_COMMANDS):
        assert plan.item_refusal(1, payload_item(command), plan.MISSION, store, geodesy.Home()) is None, command
    # DO_FENCE_ENABLE is not in PX4's mission list either (MAV_MISSION_UNSUPPORTED there too)
    refusal = plan.item_refusal(1, payload_item(C.MAV_CMD_DO_FENCE_ENABLE), plan.MISSION, store, geodesy.Home())
    assert refusal.result == C.MAV_MISSION_UNSUPPORTED and "DO_FENCE_ENABLE" in refusal.text


def same_angle(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or abs(a - b) < 1e-3


async def camera_mission_flight(port):
    async with session(port) as (system, srv):
        mission, action, tel = MissionAsync(system), ActionAsync(system), TelemetryAsync(system)
        plan = [waypoint(3.0, 0.0, 3.0, camera_action=Cam.TAKE_PHOTO, gimbal_pitch_deg=-45.0, gimbal_yaw_deg=30.0),
                waypoint(3.0, 3.0, 3.0, camera_action=Cam.START_VIDEO, gimbal_pitch_deg=-90.0, gimbal_yaw_deg=0.0),
                waypoint(0.0, 3.0, 3.0, camera_action=Cam.STOP_VIDEO)]
        await mission.upload_mission(MissionPlan(plan))
        back = (await mission.download_mission()).mission_items
        assert [b.camera_action for b in back] == [p.camera_action for p in plan]
        for got, sent in zip(back, plan):
            assert abs(got.latitude_deg - sent.latitude_deg) < 1e-7
            assert same_angle(got.gimbal_pitch_deg, sent.gimbal_pitch_deg), (got.gimbal_pitch_deg, sent)
            assert same_angle(got.gimbal_yaw_deg, sent.gimbal_yaw_deg)

        await action.arm()
        await mission.start_mission()
        await until(mission.is_mission_finished, 40.0, "the mission finished")
        n, e, d = await ned(tel)
        assert math.dist((n, e), (0.0, 3.0)) < 0.5 and abs(d + 3.0) < 0.5, (n, e, d, srv.console())


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_mavsdk_mission_with_camera_actions_and_gimbal_angles_uploads_round_trips_and_flies():
    asyncio.run(asyncio.wait_for(camera_mission_flight(free_udp_port()), 90.0))
