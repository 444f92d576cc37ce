"""MAVSDK-Python (the native binding, 4.x) and missions on the real server: the Mission plugin uploads,
downloads, starts (a mode change to AUTO.MISSION), follows the progress and sees the mission finish,
with RTL after it; MissionRaw imports a QGroundControl .plan (mission, fence, rally points), uploads and
downloads all three, and the mission flown ends at the rally point."""

import asyncio
import math
from pathlib import Path

import pytest
from mavsdk_support import lat_lon, ned, session, waypoint
from sitl_support import free_udp_port, until

pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission import MissionAsync, MissionPlan  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402

from tiltsitl.base import geodesy  # noqa: E402

pytestmark = pytest.mark.slow(30)  # about 30 s on an idle machine: started early in a parallel run

PLAN = Path(__file__).resolve().parents[2] / "data" / "square.plan"
HOME = geodesy.Home()


async def not_armed(tel):
    return not await tel.armed()


async def mission_plugin_flight(port):
    async with session(port, "--param", "RTL_RETURN_ALT=5") as (system, srv):
        mission, action, tel = MissionAsync(system), ActionAsync(system), TelemetryAsync(system)
        plan = [waypoint(4.0, 0.0, 3.0), waypoint(4.0, 4.0, 4.0, loiter_time_s=1.0, yaw_deg=90.0),
                waypoint(0.0, 4.0, 3.0)]
        await mission.set_return_to_launch_after_mission(True)
        await mission.upload_mission(MissionPlan(plan))
        back = (await mission.download_mission()).mission_items
        assert len(back) == len(plan)
        for got, sent in zip(back, plan):
            assert abs(got.latitude_deg - sent.latitude_deg) < 1e-7
            assert abs(got.longitude_deg - sent.longitude_deg) < 1e-7
            assert abs(got.relative_altitude_m - sent.relative_altitude_m) < 1e-3
        assert not await mission.is_mission_finished()

        seen = []

        async def follow():
            async for p in mission.subscribe_mission_progress():
                seen.append((p.current, p.total))
        follower = asyncio.ensure_future(follow())
        await action.arm()
        await mission.start_mission()
        corners = []

        async def at_corner():
            pos = await ned(tel)
            for k, c in enumerate([(4.0, 0.0, -3.0), (4.0, 4.0, -4.0), (0.0, 4.0, -3.0)]):
                if math.dist(pos, c) < 0.3 and k not in corners:
                    corners.append(k)
            return await mission.is_mission_finished()
        await until(at_corner, 120.0, "the mission to finish")
        await until(lambda: not_armed(tel), 60.0, "RTL to land and disarm")
        follower.cancel()
        end = await ned(tel)
        texts = srv.console()
    assert corners == [0, 1, 2], corners
    assert math.hypot(end[0], end[1]) < 0.2 and abs(end[2]) < 0.05, end   # RTL landed at home
    currents = [c for c, _ in seen]
    assert currents == sorted(currents) and currents[-1] == len(plan) and {t for _, t in seen} == {len(plan)}
    assert "Mission complete: landed, disarmed after 2 s (COM_DISARM_LAND)" in texts


def test_mavsdk_mission_upload_download_start_progress_finished_and_rtl_after():
    asyncio.run(asyncio.wait_for(mission_plugin_flight(free_udp_port()), timeout=240))


async def mission_raw_flight(port):
    async with session(port, "--param", "RTL_RETURN_ALT=5") as (system, srv):
        raw, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
        imported = await raw.import_qgroundcontrol_mission(str(PLAN))
        assert [len(imported.mission_items), len(imported.geofence_items), len(imported.rally_items)] == [5, 4, 1]
        await raw.upload_mission(imported.mission_items)
        await raw.upload_geofence(imported.geofence_items)
        await raw.upload_rally_points(imported.rally_items)
        for sent, download in ((imported.mission_items, raw.download_mission),
                               (imported.geofence_items, raw.download_geofence),
                               (imported.rally_items, raw.download_rallypoints)):
            got = await download()
            assert [(g.command, g.frame, g.x, g.y) for g in got] == [(s.command, s.frame, s.x, s.y) for s in sent]
        await action.arm()
        await raw.start_mission()
        await until(raw.is_mission_finished, 120.0, "the .plan mission to finish")
        await until(lambda: not_armed(tel), 30.0, "disarmed")
        end = await ned(tel)
    assert math.dist(end[:2], (3.0, -3.0)) < 0.2, end   # the plan's RTL lands at its rally point


def test_mavsdk_mission_raw_imports_a_qgroundcontrol_plan_with_fence_and_rally_and_flies_it():
    asyncio.run(asyncio.wait_for(mission_raw_flight(free_udp_port()), timeout=240))


async def action_flight(port):
    from mavsdk.plugins.action import OrbitYawBehavior  # noqa: PLC0415 - the enum of the binding's Action only here
    async with session(port, "--param", "RTL_RETURN_ALT=6") as (system, srv):
        action, tel = ActionAsync(system), TelemetryAsync(system)
        await action.arm()
        await action.takeoff()
        await until(lambda: _height_above(tel, 2.3), 20.0, "takeoff")
        lat, lon = lat_lon(8.0, -4.0)
        await action.goto_location(lat, lon, HOME.alt_m + 4.0, 30.0)

        async def there():
            p = await ned(tel)
            yaw = (await tel.attitude_euler()).yaw_deg
            return math.dist(p, (8.0, -4.0, -4.0)) < 0.1 and abs(yaw - 30.0) < 1.0
        await until(there, 40.0, "goto_location to arrive")
        lat, lon = lat_lon(8.0, 0.0)
        await action.do_orbit(4.0, 1.5, OrbitYawBehavior.HOLD_FRONT_TO_CIRCLE_CENTER, lat, lon, HOME.alt_m + 4.0)
        radii = []

        async def orbiting():
            p = await ned(tel)
            radii.append(math.hypot(p[0] - 8.0, p[1]))
            return len(radii) > 300   # about 15 s of polling
        await until(orbiting, 60.0, "the orbit")
        await action.return_to_launch()
        await until(lambda: not_armed(tel), 90.0, "RTL to land and disarm")
        end = await ned(tel)
        texts = srv.console()
    steady = radii[len(radii) // 2:]
    assert max(abs(r - 4.0) for r in steady) < 0.15, (min(steady), max(steady))
    assert math.hypot(end[0], end[1]) < 0.2 and abs(end[2]) < 0.05
    assert "Return complete: landed, disarmed after 2 s (COM_DISARM_LAND)" in texts


async def _height_above(tel, h):
    return -(await ned(tel))[2] > h


def test_mavsdk_action_goto_location_do_orbit_and_return_to_launch():
    asyncio.run(asyncio.wait_for(action_flight(free_udp_port()), timeout=240))
