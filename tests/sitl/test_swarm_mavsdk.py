"""Two MAVSDK-Python clients fly two vehicles of one swarm at once, each through its vehicle's own
offboard port (PX4's 14540 + i), while the vehicle between them stays on the ground."""

import asyncio
import math
import time

import pytest
from mavsdk_support import Drone, _is, autopilot_on
from sitl_support import Listener, Server, until

mavsdk = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio.plugins.offboard import PositionNedYaw  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import FlightMode  # noqa: E402

from tiltsitl.mavlink import ports
from tiltsitl.mavlink.ports import free_port_offset as free_offset  # noqa: E402

TARGETS = {0: PositionNedYaw(1.0, 0.0, -1.5, 0.0), 2: PositionNedYaw(0.0, -1.0, -2.0, 30.0)}


async def fly(index: int, off: int) -> int:
    async with autopilot_on(ports.offboard_port(index, off), timeout_s=30.0) as system:
        drone = Drone(system)
        await drone.action.arm()
        await until(drone.telemetry.armed, 10.0, "armed")
        await drone.offboard.set_position_ned(TARGETS[index])
        await drone.offboard.start()
        await until(lambda: _is(drone.telemetry.flight_mode, FlightMode.OFFBOARD), 10.0, "OFFBOARD")
        await until(lambda: drone.at(TARGETS[index]), 40.0, f"vehicle {index} at {TARGETS[index]}")
        return index


async def both(off: int):
    return await asyncio.gather(fly(0, off), fly(2, off))


@pytest.mark.slow(5)   # seconds on an idle machine: make test-slow
def test_two_mavsdk_clients_fly_two_vehicles_while_the_third_holds():
    off = free_offset(3)
    gcs = Listener(ports.GCS_PORT + off)
    try:
        with Server("--count", "3", "--port-offset", str(off)) as srv:
            assert asyncio.run(asyncio.wait_for(both(off), timeout=120)) == [0, 2]
            gcs.drain()   # the flights' telemetry, still waiting: the positions wanted are those of now
            seen, deadline = {}, time.monotonic() + 30
            while len(seen) < 3 and time.monotonic() < deadline:
                for m in gcs.collect(0.5):
                    if m.get_type() == "LOCAL_POSITION_NED":
                        seen[m.get_srcSystem()] = m
            assert srv.stop() == 0
        for index, target in TARGETS.items():
            p = seen[index + 1]
            assert math.dist((p.x, p.y, p.z), (target.north_m, target.east_m, target.down_m)) < 0.1
        assert math.dist((seen[2].x, seen[2].y, seen[2].z), (0.0, 0.0, 0.0)) < 0.01   # the middle one: down
    finally:
        gcs.sock.close()
