"""What MAVSDK's Telemetry plugin reads of the messages PX4 SITL streams or answers on request, from the
real server: ground truth (``set_rate_ground_truth`` + ``ground_truth``: HIL_STATE_QUATERNION), raw_gps
and gps_info (GPS_RAW_INT), fixedwing_metrics (VFR_HUD), imu (HIGHRES_IMU), scaled_imu (SCALED_IMU),
altitude (ALTITUDE), odometry (ODOMETRY), with the sensor model and the estimator on; and MavlinkDirect
gets ATTITUDE. The vehicle is put
at rest 30 m north and 40 m east of home, facing east (the simulator's reset, from pymavlink), so every
value has an independent fact to meet: the great-circle distance and bearing of that offset, the
ground's reaction, the heading."""

import asyncio
import json
import math

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.telemetry import FixType, TelemetryAsync
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port, great_circle

from tiltsitl.base import geodesy
from tiltsitl.mavlink.wire import RESET_POSE_COMMAND

SPEED = "2"
POLL_S = 0.05
HOME = geodesy.Home()
NORTH_M, EAST_M, YAW_DEG = 30.0, 40.0, 90.0
G = 9.81


def known(x: float) -> bool:
    """A value MAVSDK has had a message for: its defaults are 0 or NaN."""
    return math.isfinite(x) and x != 0.0


async def first(getter, ready, timeout_s: float, what: str):
    """The first value of ``getter()`` for which ``ready(value)`` holds (MAVSDK returns defaults until a
    message came); fails with ``what`` after timeout_s."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        value = await getter()
        if ready(value):
            return value
        await asyncio.sleep(POLL_S)
    raise AssertionError(f"timed out waiting for {what}")


async def session(mavsdk_port: int, gcs_port: int):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    gcs = Gcs(gcs_port)
    try:
        async with Mavsdk(config) as sdk:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{mavsdk_port}")
            with Server("--endpoint", f"udpout:127.0.0.1:{mavsdk_port}", "--endpoint", f"udpout:127.0.0.1:{gcs_port}",
                        "--speed", SPEED, "--param", "SIM_SENS_PRESET=2") as srv:
                gcs.connect()
                ack = gcs.command(RESET_POSE_COMMAND, NORTH_M, EAST_M, 0.0, 0.0, 0.0, YAW_DEG)
                assert ack.result == mavlink.MAV_RESULT_ACCEPTED, gcs.texts
                system = await sdk.first_autopilot(timeout_s=15.0)
                assert system is not None, srv.console()
                await check(TelemetryAsync(system))
                await attitude_through_mavlink_direct(MavlinkDirectAsync(system))
    finally:
        gcs.close()


def near_offset(lat_deg: float, lon_deg: float, tol_m: float) -> bool:
    distance, bearing = great_circle(HOME, lat_deg, lon_deg)
    return abs(distance - math.hypot(NORTH_M, EAST_M)) < tol_m and \
        abs(bearing - math.degrees(math.atan2(EAST_M, NORTH_M))) < math.degrees(tol_m / distance)


async def check(tel: TelemetryAsync):
    # ground truth: PX4 SITL answers the rate (it was UNSUPPORTED), then the TRUE place, exact to the degE7
    await tel.set_rate_ground_truth(10.0)
    truth = await first(tel.ground_truth, lambda g: known(g.latitude_deg) and near_offset(
        g.latitude_deg, g.longitude_deg, 0.02), 10.0, "the ground truth at the reset's place")
    assert abs(truth.absolute_altitude_m - HOME.alt_m) < 1e-3
    # ODOMETRY: the estimate, in the local NED frame, at rest at the reset's place (a reset this soon after
    # the start once left it 22 m short, by the fixes of before it: tests/sitl/test_reset.py), before the
    # other checks of the estimate
    await tel.set_rate_odometry(10.0)

    def settled(o) -> bool:
        p, v = o.position_body, o.velocity_body
        return known(p.x_m) and math.dist((p.x_m, p.y_m, p.z_m), (NORTH_M, EAST_M, 0.0)) < 0.2 and \
            math.hypot(v.x_m_s, v.y_m_s, v.z_m_s) < 0.1
    odo = await first(tel.odometry, settled, 10.0, "odometry at rest at the reset's place")
    half = math.radians(YAW_DEG) / 2
    assert abs(odo.q.w - math.cos(half)) < 0.02 and abs(odo.q.z - math.sin(half)) < 0.02
    # GPS_RAW_INT (1 Hz by default, as PX4's): the sensor model's GNSS draw, cm from the truth, PX4 SITL's fix
    raw = await first(tel.raw_gps, lambda r: known(r.latitude_deg), 5.0, "raw_gps")
    assert near_offset(raw.latitude_deg, raw.longitude_deg, 0.5) and abs(raw.absolute_altitude_m - HOME.alt_m) < 0.5
    assert (raw.latitude_deg, raw.longitude_deg, raw.absolute_altitude_m) != \
        (truth.latitude_deg, truth.longitude_deg, truth.absolute_altitude_m)   # the sensor's, not the truth
    assert abs(raw.hdop - 0.7) < 1e-6 and abs(raw.vdop - 1.1) < 1e-6
    assert abs(raw.horizontal_uncertainty_m - 0.9) < 1e-6 and abs(raw.vertical_uncertainty_m - 1.78) < 1e-6
    info = await first(tel.gps_info, lambda i: i.num_satellites > 0, 5.0, "gps_info")
    assert (info.num_satellites, info.fix_type) == (10, FixType.FIX_3D)
    # VFR_HUD (5 Hz by default): the estimate's heading and altitude, at rest, disarmed
    hud = await first(tel.fixedwing_metrics, lambda h: known(h.absolute_altitude_m), 5.0, "fixedwing_metrics")
    assert abs(hud.heading_deg - YAW_DEG) <= 1.0 and abs(hud.absolute_altitude_m - HOME.alt_m) < 0.5
    assert hud.throttle_percentage == 0.0 and abs(hud.groundspeed_m_s) < 0.2 and math.isnan(hud.airspeed_m_s)
    # the accelerometers: the ground's reaction, -g down, in HIGHRES_IMU (m/s^2) and SCALED_IMU (mG)
    imu = await first(tel.imu, lambda m: known(m.acceleration_frd.down_m_s2), 5.0, "imu")
    assert abs(imu.acceleration_frd.down_m_s2 + G) < 0.01
    await tel.set_rate_scaled_imu(10.0)
    scaled = await first(tel.scaled_imu, lambda m: known(m.acceleration_frd.down_m_s2), 5.0, "scaled_imu")
    assert abs(scaled.acceleration_frd.down_m_s2 + G) < 0.02
    # ALTITUDE: the estimate above sea level and above home
    await tel.set_rate_altitude(5.0)
    alt = await first(tel.altitude, lambda a: known(a.altitude_amsl_m), 5.0, "altitude")
    assert abs(alt.altitude_amsl_m - HOME.alt_m) < 0.5 and abs(alt.altitude_relative_m) < 0.5


async def attitude_through_mavlink_direct(direct: MavlinkDirectAsync, count: int = 10):
    """MAVSDK's MavlinkDirect (what ``mavlink_direct_receive`` reads) gets ATTITUDE with the reset's yaw.
    (The MAVSDK of the issue's examples kept only the last 280 bytes of a datagram and saw none from a
    batched one; this in-process MAVSDK 4.1 reads batched datagrams too, so here it is a check of the
    message, and tests/sitl/protocol/test_datagrams.py is the check of the wire.)"""
    got = []

    async def collect():
        async for m in direct.subscribe_message("ATTITUDE"):
            got.append(json.loads(m.fields_json))
            if len(got) == count:
                return
    await asyncio.wait_for(collect(), timeout=5.0)
    assert all(abs(math.degrees(f["yaw"]) - YAW_DEG) < 1.0 for f in got), got[-1]


def test_mavsdk_reads_ground_truth_gps_hud_imu_altitude_odometry_of_a_known_place_and_mavlink_direct_attitude():
    asyncio.run(asyncio.wait_for(session(free_udp_port(), free_udp_port()), timeout=60))
