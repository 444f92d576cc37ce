"""MAVSDK-Python (the native binding, 4.x) flies the real server: connect with its own ``udpin://`` URL,
arm, offboard to two positions with yaw, a tilted attitude (PX4's attitude offboard: it moves sideways), land."""

import asyncio
import math

# MAVSDK is a test dependency (pyproject.toml, [test]): missing, these tests fail rather than skip
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.offboard import Attitude, PositionNedYaw
from mavsdk.asyncio.plugins.telemetry import FlightMode, LandedState
from mavsdk_support import ANGLE_TOL_DEG, SPEED, Drone, _is, angle_deg
from sitl_support import Server, free_udp_port, until

from tiltsitl.base.params import BY_NAME


async def flight(port: int):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")  # MAVSDK's spelling, not pymavlink's
        with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", SPEED) as srv:
            system = await sdk.first_autopilot(timeout_s=15.0)
            assert system is not None, srv.console()
            drone = Drone(system)
            assert await drone.telemetry.flight_mode() == FlightMode.HOLD
            await drone.action.arm()
            await until(drone.telemetry.armed, 5.0, "armed")

            first = PositionNedYaw(3.0, 0.0, -2.5, 90.0)
            await drone.offboard.set_position_ned(first)
            await drone.offboard.start()
            await until(lambda: _is(drone.telemetry.flight_mode, FlightMode.OFFBOARD), 5.0, "OFFBOARD")
            await drone.fly_to(first)
            second = PositionNedYaw(0.0, 2.0, -3.0, -45.0)
            await drone.fly_to(second)

            # a tilted attitude alone: as PX4's attitude offboard, the thrust (the weight carried, MPC_THR_HOVER
            # over the tilt's cosines) along the tilted body moves the vehicle sideways at its height
            carried = BY_NAME["MPC_THR_HOVER"].default / (math.cos(math.radians(10.0)) * math.cos(math.radians(15.0)))
            await drone.offboard.set_attitude(Attitude(10.0, 15.0, -45.0, carried))

            async def tilted():
                e = await drone.euler()
                return (angle_deg(e.roll_deg, 10.0) < ANGLE_TOL_DEG and angle_deg(e.pitch_deg, 15.0) < ANGLE_TOL_DEG
                        and angle_deg(e.yaw_deg, -45.0) < ANGLE_TOL_DEG)
            await until(tilted, 10.0, "roll 10, pitch 15, yaw -45")

            async def moved():
                p = await drone.position()
                return math.dist((p.north_m, p.east_m), (0.0, 2.0)) > 1.0
            await until(moved, 10.0, "moved sideways by the tilted thrust")
            assert abs((await drone.position()).down_m + 3.0) < 0.1

            await drone.action.land()
            await until(lambda: _is(drone.telemetry.flight_mode, FlightMode.LAND), 5.0, "LAND")
            await until(lambda: _not(drone.telemetry.armed), 20.0, "disarmed after landing")
            assert await drone.telemetry.landed_state() == LandedState.ON_GROUND
            assert abs((await drone.position()).down_m) < 0.01
            texts = srv.console()
        assert srv.returncode == 0
        assert "Landing complete, disarmed after 2 s (COM_DISARM_LAND)" in texts


async def _not(getter):
    return not await getter()


def test_mavsdk_flies_offboard_positions_a_tilted_attitude_and_lands():
    asyncio.run(asyncio.wait_for(flight(free_udp_port()), timeout=90))
