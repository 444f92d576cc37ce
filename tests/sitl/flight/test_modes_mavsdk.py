"""The modes of issue 19 flown by MAVSDK-Python over UDP against the real server: ALTCTL through the
ManualControl plugin (climb at MPC_Z_VEL_MAX_UP at full stick, the height held when centred), attitude
offboard with a scalar thrust (climb above MPC_THR_HOVER, hold at it, a roll accelerating at g tan(roll)),
FollowMe behind a moving target, and LogFiles told there are no logs. One server per test; the vehicle's own
velocity and position are judged (closed forms), so the wall clock only bounds the waits."""

import asyncio
import math

import numpy as np
import pytest
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.follow_me import FollowMeAsync
from mavsdk.asyncio.plugins.log_files import LogFilesAsync
from mavsdk.asyncio.plugins.manual_control import ManualControlAsync
from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
from mavsdk.asyncio.plugins.telemetry import FlightMode, TelemetryAsync
from mavsdk.plugins.follow_me import Config, TargetLocation
from mavsdk.plugins.log_files import LogFilesError, LogFilesResult
from sitl_support import Server, free_udp_port

from tiltsitl.base.geodesy import Home, ned_to_geodetic
from tiltsitl.base.params import BY_NAME

pytestmark = pytest.mark.slow(30)  # about 30 s on an idle machine: started early in a parallel run

POLL_S = 0.05


async def until(predicate, timeout_s, what, each=None):
    """Poll the async predicate until true (``each()`` awaited in between); fail after timeout_s."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        if each is not None:
            await each()
        if await predicate():
            return
        await asyncio.sleep(POLL_S)
    raise AssertionError(f"timed out waiting for {what}")


async def connected(sdk, port, srv):
    await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
    system = await sdk.first_autopilot(timeout_s=15.0)
    assert system is not None, srv.console()
    return system


def run(flight, *server_args, timeout_s=90):
    port = free_udp_port()

    async def main():
        config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(config) as sdk:
            with Server("--endpoint", f"udpout:127.0.0.1:{port}", *server_args) as srv:
                await flight(await connected(sdk, port, srv), srv)
            assert srv.returncode == 0
    asyncio.run(asyncio.wait_for(main(), timeout=timeout_s))


async def takeoff(system, altitude_m=2.5):
    action, telemetry = ActionAsync(system), TelemetryAsync(system)
    await action.set_takeoff_altitude(altitude_m)
    await action.arm()
    await action.takeoff()

    async def up():
        return -(await telemetry.position_velocity_ned()).position.down_m > altitude_m - 0.05

    await until(up, 20.0, f"takeoff to {altitude_m} m")
    return action, telemetry


def test_log_files_hears_that_there_are_no_logs():
    """PX4's answer with no logs (one LOG_ENTRY, num_logs 0) is what MAVSDK 4.1 reports as NO_LOGFILES
    ("No logs available", its log_files_impl.cpp), at once: not the TIMEOUT of an unanswered request."""
    async def flight(system, srv):
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(LogFilesError) as e:
            await LogFilesAsync(system).get_entries()
        assert e.value.result == LogFilesResult.NO_LOGFILES and loop.time() - t0 < 2.0
    run(flight, "--speed", "4")


def test_mavsdk_altitude_control_climbs_at_full_stick_and_holds_centred():
    async def flight(system, srv):
        action, telemetry = await takeoff(system, 4.5)    # above MPC_LAND_ALT1 (set to 4 m): no ground slowdown
        manual = ManualControlAsync(system)
        sticks = [0.0, 0.0, 0.5, 0.0]              # x, y, z (0..1, 0.5 centred), r

        async def send():
            await manual.set_manual_control_input(*sticks)

        for _ in range(5):
            await send()
            await asyncio.sleep(POLL_S)
        await manual.start_altitude_control()

        async def in_altctl():
            return await telemetry.flight_mode() == FlightMode.ALTCTL
        await until(in_altctl, 5.0, "ALTCTL", each=send)

        v_up = BY_NAME["MPC_Z_VEL_MAX_UP"].default
        sticks[2] = 1.0

        async def climbing():
            return abs(-(await telemetry.position_velocity_ned()).velocity.down_m_s - v_up) < 0.03
        await until(climbing, 10.0, f"climbing at {v_up} m/s", each=send)
        sticks[2] = 0.5

        async def stopped():
            return abs((await telemetry.position_velocity_ned()).velocity.down_m_s) < 0.01
        await until(stopped, 10.0, "the climb stopped", each=send)
        held = (await telemetry.position_velocity_ned()).position.down_m
        for _ in range(20):                        # ~1 s wall, 2 s of the vehicle's: the height stays
            await send()
            await asyncio.sleep(POLL_S)
        assert abs((await telemetry.position_velocity_ned()).position.down_m - held) < 0.03
        assert await telemetry.flight_mode() == FlightMode.ALTCTL
    run(flight, "--speed", "2", "--param", "MPC_LAND_ALT1=4", "--param", "MPC_LAND_ALT2=3")


def kinematic_acceleration(s1, s2):
    """The constant acceleration between two (position, speed) samples of one axis: (v2^2 - v1^2) / 2 dx.
    Position and speed come from one LOCAL_POSITION_NED each, so no clock is needed."""
    (x1, v1), (x2, v2) = s1, s2
    return (v2 * v2 - v1 * v1) / (2.0 * (x2 - x1))


def test_mavsdk_attitude_offboard_climbs_hovers_and_a_roll_accelerates_at_g_tan_roll():
    hover, g = BY_NAME["MPC_THR_HOVER"].default, 9.81
    climb = hover + 0.1                              # 0.7 with PX4 SITL's MPC_THR_HOVER 0.6

    async def flight(system, srv):
        action, telemetry, offboard = ActionAsync(system), TelemetryAsync(system), OffboardAsync(system)

        async def up():
            pv = await telemetry.position_velocity_ned()
            return -pv.position.down_m, -pv.velocity.down_m_s

        async def east():
            pv = await telemetry.position_velocity_ned()
            return pv.position.east_m, pv.velocity.east_m_s

        async def sample_above(height_m):
            await until(lambda: _above(up, height_m), 20.0, f"above {height_m} m")
            return await up()

        await action.arm()
        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, climb))
        await offboard.start()                       # on the ground, thrust 0.6: it climbs
        s1, s2 = await sample_above(1.0), await sample_above(3.0)
        assert abs(kinematic_acceleration(s1, s2) - g * (climb / hover - 1.0)) < 0.1

        await offboard.set_attitude(Attitude(0.0, 0.0, 0.0, hover))   # the weight carried: the speed stays
        await asyncio.sleep(0.3)
        v1 = (await up())[1]
        await asyncio.sleep(1.0)
        assert abs((await up())[1] - v1) < 0.05

        roll = math.radians(10.0)
        await offboard.set_attitude(Attitude(10.0, 0.0, 0.0, hover / math.cos(roll)))
        await asyncio.sleep(0.3)
        e1, v_up = await east(), (await up())[1]
        await until(lambda: _east_beyond(east, e1[0] + 3.0), 20.0, "3 m east")
        e2 = await east()
        assert abs(kinematic_acceleration(e1, e2) - g * math.tan(roll)) < 0.1
        assert abs((await up())[1] - v_up) < 0.05   # the weight still carried
        assert (await telemetry.flight_mode()) == FlightMode.OFFBOARD
    run(flight, "--speed", "2")


async def _above(up, height_m):
    return (await up())[0] > height_m


async def _east_beyond(east, east_m):
    return (await east())[0] > east_m


def test_mavsdk_follow_me_ends_behind_a_moving_target_at_the_height():
    home, speed, distance, height = Home(), 2.0, 5.0, 8.0

    async def flight(system, srv):
        action, telemetry = await takeoff(system)
        follow = FollowMeAsync(system)
        await follow.set_config(Config(follow_height_m=height, follow_distance_m=distance, responsiveness=0.1,
                                       altitude_mode=Config.FollowAltitudeMode.CONSTANT,
                                       max_tangential_vel_m_s=5.0, follow_angle_deg=180.0))
        north = [10.0]                               # the target walks north at 2 m/s (of the vehicle's clock)

        async def place_target():
            lat, lon, alt = ned_to_geodetic(np.array([north[0], 0.0, 0.0]), home)
            await follow.set_target_location(TargetLocation(float(lat), float(lon), float(alt), speed, 0.0, 0.0))

        await follow.start()                         # MAVSDK takes a target only once FollowMe is active

        async def following():
            return await telemetry.flight_mode() == FlightMode.FOLLOW_ME
        await until(following, 5.0, "FOLLOW_ME")

        async def vehicle_s():                       # the vehicle's clock: HIGHRES_IMU's time_usec
            return (await telemetry.imu()).timestamp_us * 1e-6

        t0, n0 = await vehicle_s(), north[0]

        async def walk():
            north[0] = n0 + speed * (await vehicle_s() - t0)
            await place_target()

        lag = speed / BY_NAME["POS_K_X"].default     # the position loop without feed-forward (CTL_FF_VEL 0)

        async def errors():
            pv = await telemetry.position_velocity_ned()
            p, v = pv.position, pv.velocity
            return (math.dist((p.north_m, p.east_m, p.down_m), (north[0] - distance - lag, 0.0, -height)),
                    math.hypot(v.north_m_s - speed, v.east_m_s))

        async def behind():
            position_m, velocity_m_s = await errors()
            return position_m < 0.5 and velocity_m_s < 0.2
        await until(behind, 40.0, "settled behind the target", each=walk)
        worst = (0.0, 0.0)
        for _ in range(20):                          # and it stays there (1 s wall, 2 s of the vehicle's)
            await walk()
            worst = tuple(max(a, b) for a, b in zip(worst, await errors()))
            await asyncio.sleep(POLL_S)
        # MAVSDK resends the last target once a wall second, so the estimator sees it in steps: bounds of that size
        assert worst[0] < 1.0 and worst[1] < 0.4, worst
        assert abs((await telemetry.attitude_euler()).yaw_deg) < 5.0       # facing the target, north
        await follow.stop()

        async def holding():
            return await telemetry.flight_mode() == FlightMode.HOLD
        await until(holding, 5.0, "HOLD after FollowMe stop")
    run(flight, "--speed", "2")
