"""A bad radio between MAVSDK and the real server: a UDP relay on 127.0.0.1 that drops 20 % of the
datagrams, duplicates 5 % and holds some back to send after the next one (reordering), both ways.
A 50-item mission is uploaded, downloaded back intact and flown to the end."""

import asyncio
import math
import random

import pytest
from sitl_support import LossyRelay, Server, free_udp_port

pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.mission_raw import MissionItem, MissionRawAsync  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from test_mavsdk_mission import lat_lon, until  # noqa: E402

SEED = 7
ITEMS = 50
SPEED = "4"


def mission_items():
    """Takeoff, 48 waypoints round a 3 m square at 2.5 m, land: 50 items."""
    corners = [(0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0)]
    items = [(22, 0.0, 0.0, 2.5)]
    for k in range(ITEMS - 2):
        a, b = corners[(k // 4) % 4], corners[(k // 4 + 1) % 4]
        f = (k % 4) / 4.0
        items.append((16, a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), 2.5))
    items.append((21, 0.0, 0.0, 0.0))
    out = []
    for seq, (cmd, n, e, z) in enumerate(items):
        lat, lon = lat_lon(n, e)
        out.append(MissionItem(seq, 6, cmd, 1 if seq == 0 else 0, 1, 0.0, 0.3 if cmd == 16 else 0.0, 0.0,
                               float("nan"), round(lat * 1e7), round(lon * 1e7), z, 0))
    return out


async def lossy_flight(client_port: int, relay: LossyRelay):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        with Server("--endpoint", f"udpout:127.0.0.1:{relay.vehicle_port}", "--speed", SPEED) as srv:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{client_port}")
            system = await sdk.first_autopilot(timeout_s=30.0)
            assert system is not None
            raw, action, tel = MissionRawAsync(system), ActionAsync(system), TelemetryAsync(system)
            items = mission_items()
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            await raw.upload_mission(items)
            t1 = loop.time()
            back = await raw.download_mission()
            t2 = loop.time()
            assert [(b.seq, b.command, b.x, b.y, b.z) for b in back] == [(i.seq, i.command, i.x, i.y, i.z) for i in items]
            for attempt in range(5):   # a command and its ACK can both be lost: MAVSDK tries 4 times, we more
                try:
                    await action.arm()
                    break
                except Exception:  # noqa: BLE001 - ActionError after MAVSDK's own retries
                    await asyncio.sleep(0.5)
            await raw.start_mission()
            await until(raw.is_mission_finished, 240.0, "the 50-item mission to finish over the lossy link")

            async def disarmed():
                return not await tel.armed()
            await until(disarmed, 60.0, "disarmed after the landing")
            p = (await tel.position_velocity_ned()).position
            console = srv.console()
        assert srv.returncode == 0
    return t1 - t0, t2 - t1, (p.north_m, p.east_m, p.down_m), console


def test_a_50_item_mission_goes_up_comes_back_and_is_flown_through_a_lossy_reordering_link(capsys):
    client_port = free_udp_port()
    with LossyRelay(client_port, random.Random(SEED)) as relay:
        up_s, down_s, end, console = asyncio.run(asyncio.wait_for(lossy_flight(client_port, relay), timeout=400))
    c = relay.counts
    assert c["dropped"] > 0.15 * c["in"] and c["duplicated"] > 0 and c["reordered"] > 0
    assert math.hypot(end[0], end[1]) < 0.2 and abs(end[2]) < 0.05
    assert f"mission of {ITEMS} items uploaded" in console and "Mission complete: landed, disarmed" in console
    with capsys.disabled():
        print(f"\nlossy link: {c}; upload {up_s:.1f} s, download {down_s:.1f} s (wall)")
