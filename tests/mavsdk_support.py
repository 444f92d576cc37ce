"""MAVSDK-Python helpers the tests that fly through MAVSDK share: a session on a fresh server, the
plugins of one vehicle (``Drone``), places as MAVSDK's degrees and MissionItems around PX4 SITL's home."""

from __future__ import annotations

import contextlib
import math

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.mission import MissionItem
from mavsdk.asyncio.plugins.offboard import OffboardAsync, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mission_support import HOME, M_PER_DEG_LAT
from sitl_support import Server, until

SPEED = "4"   # the sessions' --speed: MAVSDK's own timeouts run on the wall clock
POSITION_TOL_M = 0.05
ANGLE_TOL_DEG = 1.0


def angle_deg(a, b):
    """|a - b| in degrees, wrapped to [0, 180]."""
    return abs((a - b + 180.0) % 360.0 - 180.0)


class Drone:
    def __init__(self, system):
        self.action, self.offboard, self.telemetry = ActionAsync(system), OffboardAsync(system), TelemetryAsync(system)

    async def position(self):
        return (await self.telemetry.position_velocity_ned()).position

    async def euler(self):
        return await self.telemetry.attitude_euler()

    async def at(self, target: PositionNedYaw) -> bool:
        p, e = await self.position(), await self.euler()
        dist = math.dist((p.north_m, p.east_m, p.down_m), (target.north_m, target.east_m, target.down_m))
        return dist < POSITION_TOL_M and angle_deg(e.yaw_deg, target.yaw_deg) < ANGLE_TOL_DEG

    async def fly_to(self, target: PositionNedYaw):
        await self.offboard.set_position_ned(target)
        await until(lambda: self.at(target), 15.0, f"position {target}")


async def _is(getter, value):
    return await getter() == value


def lat_lon(north_m, east_m):
    return (HOME.lat_deg + north_m / M_PER_DEG_LAT,
            HOME.lon_deg + east_m / (M_PER_DEG_LAT * math.cos(math.radians(HOME.lat_deg))))


@contextlib.asynccontextmanager
async def session(port, *server_args):
    """MAVSDK connected to a fresh ``tiltsitl serve`` that sends to ``port``: (system, server). The
    server must stop cleanly at the end."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED, *server_args) as srv:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None, srv.console()
            yield system, srv
        assert srv.returncode == 0


@contextlib.asynccontextmanager
async def autopilot_on(port, timeout_s: float = 15.0):
    """MAVSDK connected to a server (already running) that sends to ``port``: its autopilot's system."""
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=timeout_s)
        assert system is not None
        yield system


async def ned(tel):
    p = (await tel.position_velocity_ned()).position
    return p.north_m, p.east_m, p.down_m


def waypoint(north_m, east_m, alt_m, **kw):
    lat, lon = lat_lon(north_m, east_m)
    return MissionItem(latitude_deg=lat, longitude_deg=lon, relative_altitude_m=alt_m, is_fly_through=False,
                       speed_m_s=2.0, acceptance_radius_m=0.3, **kw)
