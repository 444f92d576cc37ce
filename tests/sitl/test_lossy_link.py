"""A bad radio between the ground stations and the real server: a UDP relay on 127.0.0.1 that drops 20 % of
the datagrams, duplicates 5 % and holds some back to send after the next one (reordering), both ways,
each client's copy of the vehicle's stream with its own fate. A 50-item mission is uploaded, downloaded
back intact and flown to the end.

Who does what, and why: the transfers and the commands go through our own client (``gcs.plan.Transfer``
and ``gcs.link.Link``), which retries every step for as long as a total deadline allows, so that a lost
datagram costs time, never the run. MAVSDK is on the same relay for what it does reliably there: finding
the vehicle and following its streamed telemetry (armed, position), state sent again and again. Its
mission transfer gives each step a fixed 6 tries (MavlinkMissionTransferClient: retries = 5) and its
commands 5: with a try lost with p = 0.36..0.44 here, 0.2..0.7 % of the steps fail, 10..30 % of 51-step
downloads; the old form of this test, MAVSDK's MissionRaw through the relay, failed about one run in six
(three runs of it with this branch all passed: the failure is a matter of chance, not of a bug).

The chance that this test fails by the link (the relay's worst case per datagram: a request from a
client is lost with p <= 0.3, 0.2 dropped and 0.1 held back until that client's next datagram; an answer
with p <= 0.2; so one try of a step fails with q <= 1 - 0.7 x 0.8 = 0.44):

* each transfer (upload, download: 51 steps each, the count and 50 items; the upload's last step is
  answered by the ACK, which the vehicle repeats and also gives again for the last item) may take
  DEADLINE_S = 60 s at STEP_S = 0.25 s a try, K = 240 tries: P(fewer than 51 of 240 succeed) =
  P(Binomial(240, 0.56) < 51) = 8e-29, twice;
* the vehicle cancels an upload after 5 s (client time) without an item: at least 20 sends of the item
  in that time, each lost with p <= 0.3: 0.3^19 x 51 items = 6e-9;
* arming and AUTO.MISSION: COMMAND_ATTEMPTS_LOSSY = 40 tries of 0.5 s each: 0.44^40 = 5e-15, twice;
* our link declared lost (no HEARTBEAT, 1 Hz, for LINK_LOST_S = 30 s): 0.3^30 = 2e-16 per 30 s window,
  a few hundred windows: < 1e-13;
* the mission's end, MISSION_CURRENT (1 Hz) with MISSION_STATE_COMPLETE, and MAVSDK's armed (HEARTBEAT,
  1 Hz) and position (50 Hz), each waited for up to 60 s: <= 0.3^60 each.

In all < 1e-8 per run; what remains is the machine's speed, which the deadlines of 60 s and more outlast.
"""

import asyncio
import math
import random

import numpy as np
import pytest
from mavsdk_support import lat_lon
from sitl_support import LossyRelay, Server, free_udp_port, until

from gcs.link import Link, LinkError
from gcs.plan import MISSION, Transfer
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.plan_item import PlanItem

pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from pymavlink.dialects.v20 import common as C  # noqa: E402

pytestmark = pytest.mark.slow(45)  # about 45 s on an idle machine: started early in a parallel run

SEED = 7
ITEMS = 50
SPEED = "4"
STEP_S, DEADLINE_S = 0.25, 60.0    # a transfer step's retry (PX4's own mission retry), one transfer's deadline
COMMAND_ATTEMPTS_LOSSY = 40
LINK_LOST_S = 30.0


def mission_items():
    """Takeoff, 48 waypoints round a 3 m square at 2.5 m (flown through: no hold time), land: 50 items."""
    corners = [(0.0, 0.0), (3.0, 0.0), (3.0, 3.0), (0.0, 3.0)]
    items = [(22, 0.0, 0.0, 2.5)]
    for k in range(ITEMS - 2):
        a, b = corners[(k // 4) % 4], corners[(k // 4 + 1) % 4]
        f = (k % 4) / 4.0
        items.append((16, a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]), 2.5))
    items.append((21, 0.0, 0.0, 0.0))
    out = []
    for cmd, n, e, z in items:
        lat, lon = lat_lon(n, e)
        out.append(PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, (0.0, 0.3 if cmd == 16 else 0.0, 0.0, math.nan),
                            round(lat * 1e7), round(lon * 1e7), z))
    return out


def transfer_and_start(link_port: int) -> tuple[float, float, list, list]:
    """Our client: upload, download back, AUTO.MISSION, arm, until the mission is complete (blocking)."""
    link = Link.open(f"udpin:127.0.0.1:{link_port}")
    try:
        link.link_lost_s = LINK_LOST_S
        link.wait_vehicle(60.0)
        t = Transfer(link, step_timeout_s=STEP_S, deadline_s=DEADLINE_S)
        items = mission_items()
        t0 = link.clock()
        t.upload(items, MISSION)
        t1 = link.clock()
        back = t.download(MISSION)
        t2 = link.clock()
        link.set_mode(modes.MISSION, attempts=COMMAND_ATTEMPTS_LOSSY)   # QGroundControl's flow: mode, then arm
        link.arm(attempts=COMMAND_ATTEMPTS_LOSSY)
        link.wait_for(lambda m: m is not None and m.get_type() == "MISSION_CURRENT"
                      and m.mission_state == C.MISSION_STATE_COMPLETE, 240.0, "the mission's end")
        return t1 - t0, t2 - t1, items, back
    finally:
        link.close()


async def lossy_flight(mavsdk_port: int, link_port: int, relay: LossyRelay):
    config = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(config) as sdk:
        with Server("--endpoint", f"udpout:127.0.0.1:{relay.vehicle_port}", "--speed", SPEED) as srv:
            await sdk.add_any_connection(f"udpin://127.0.0.1:{mavsdk_port}")
            system = await sdk.first_autopilot(timeout_s=60.0)
            assert system is not None
            tel = TelemetryAsync(system)
            up_s, down_s, items, back = await asyncio.to_thread(transfer_and_start, link_port)
            assert [(b.frame, b.command, b.x, b.y, b.z) for b in back] == [(i.frame, i.command, i.x, i.y, i.z)
                                                                          for i in items]
            assert all(np.allclose(np.float32(b.params), np.float32(i.params), equal_nan=True)
                       for b, i in zip(back, items))

            async def disarmed():
                return not await tel.armed()
            await until(disarmed, 60.0, "disarmed after the landing")
            p = (await tel.position_velocity_ned()).position
        console = srv.console()   # all of it: the server has stopped
        assert srv.returncode == 0
    return up_s, down_s, (p.north_m, p.east_m, p.down_m), console


def test_a_50_item_mission_goes_up_comes_back_and_is_flown_through_a_lossy_reordering_link(capsys):
    mavsdk_port, link_port = free_udp_port(), free_udp_port()
    with LossyRelay((mavsdk_port, link_port), random.Random(SEED)) as relay:
        up_s, down_s, end, console = asyncio.run(asyncio.wait_for(lossy_flight(mavsdk_port, link_port, relay),
                                                                  timeout=600))
    c = relay.counts
    assert c["dropped"] > 0.15 * c["in"] and c["duplicated"] > 0 and c["reordered"] > 0
    assert math.hypot(end[0], end[1]) < 0.2 and abs(end[2]) < 0.05
    assert f"mission of {ITEMS} items uploaded" in console
    assert "Mission complete: landed, disarmed after 2 s (COM_DISARM_LAND)" in console
    with capsys.disabled():
        print(f"\nlossy link: {c}; upload {up_s:.1f} s, download {down_s:.1f} s (wall)")


def test_a_transfer_with_a_deadline_retries_until_it_and_then_says_so():
    """Nothing answers (the vehicle heard, then gone): the download tries every STEP_S until its 1 s
    deadline, no longer, and names the step, the deadline and the tries; without a deadline, the spec's
    MAX_RETRIES + 1 tries."""
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", expect_exit=-9) as srv:
        link = Link.open(f"udpin:127.0.0.1:{port}")
        try:
            link.wait_vehicle(30.0)
            srv.kill()
            link.link_lost_s = LINK_LOST_S
            t0 = link.clock()
            with pytest.raises(LinkError) as e:
                Transfer(link, step_timeout_s=STEP_S, deadline_s=1.0).download(MISSION)
            took = link.clock() - t0
            assert "no answer: the mission count, within the 1 s deadline" in str(e.value) and "tries of 0.25 s" in str(e.value)
            assert 1.0 <= took < 1.0 + 2 * STEP_S
            with pytest.raises(LinkError, match=r"after 6 tries of 0.25 s"):
                Transfer(link, step_timeout_s=STEP_S).download(MISSION)
        finally:
            link.close()
