"""Pass-through waypoints over UDP: the real server, a mission uploaded by our pymavlink client
(``gcs.plan.Transfer``), flown in AUTO.MISSION and recorded from LOCAL_POSITION_NED. Four collinear
waypoints (and a fifth) are flown without stopping (the ground speed from 2 m past the first to the fourth
stays above SPEED_SHARE of cruise), then a 90 degree corner is cut by less than the acceptance radius."""

import math

import numpy as np
import pytest
from mavsdk_support import lat_lon
from pymavlink.dialects.v20 import common as C
from sitl_support import Server, free_udp_port, polyline_distance

from gcs.link import Link
from gcs.plan import MISSION, Transfer
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.plan_item import PlanItem

ACCEPT_M, CRUISE = 2.0, 2.0       # NAV_ACC_RAD (see test_navigator: the vehicle trails its reference), MPC_XY_CRUISE
ALT_M = 3.0
ROUTE = [(0.0, 0.0), (8.0, 0.0), (16.0, 0.0), (24.0, 0.0), (32.0, 0.0), (32.0, 8.0)]   # a line, then a right angle
STRAIGHT = 4                      # the first four waypoints: 0 m to 24 m north
SPEED_SHARE = 0.9                 # from 2 m past the first to the fourth waypoint, never below this share of cruise


def items():
    out = [PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, math.nan),
                    *(round(v * 1e7) for v in lat_lon(0.0, 0.0)), ALT_M)]
    for n, e in ROUTE:
        lat, lon = lat_lon(n, e)
        out.append(PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, C.MAV_CMD_NAV_WAYPOINT, (0.0, 0.0, 0.0, math.nan),
                            round(lat * 1e7), round(lon * 1e7), ALT_M))
    return out


@pytest.mark.slow(8)   # seconds on an idle machine: make test-slow
def test_over_udp_collinear_waypoints_are_flown_through_and_a_corner_is_cut_within_the_acceptance_radius(capsys):
    port = free_udp_port()
    with Server("--endpoint", f"udpout:127.0.0.1:{port}", "--speed", "4", "--param", f"NAV_ACC_RAD={ACCEPT_M:g}",
                "--param", f"MPC_XY_CRUISE={CRUISE:g}") as srv:
        link = Link.open(f"udpin:127.0.0.1:{port}")
        try:
            link.wait_vehicle(30.0)
            Transfer(link).upload(items(), MISSION)
            link.set_mode(modes.MISSION)
            link.arm()
            track = []

            def record(m):
                if m is not None and m.get_type() == "LOCAL_POSITION_NED":
                    track.append((m.x, m.y, m.z, m.vx, m.vy))
                return m is not None and m.get_type() == "MISSION_CURRENT" and m.seq == len(ROUTE) \
                    and track and math.dist(track[-1][:2], ROUTE[-1]) < 0.3
            link.wait_for(record, 120.0, "the last waypoint")
        finally:
            link.close()
        assert srv.stop() == 0
    t = np.array(track)
    line = (t[:, 0] > ROUTE[0][0] + 2.0) & (t[:, 0] < ROUTE[STRAIGHT - 1][0]) & (np.abs(t[:, 1]) < 0.5)
    speed = np.hypot(t[line, 3], t[line, 4])
    cut = max(polyline_distance(p, [(n, e) for n, e in ROUTE]) for p in t[t[:, 2] < -ALT_M + 0.3, :2])
    with capsys.disabled():
        print(f"\npass-through over UDP: ground speed from waypoint 1 to 4 {speed.min():.2f}..{speed.max():.2f} "
              f"m/s (cruise {CRUISE:g}), path at most {cut:.2f} m off the legs (NAV_ACC_RAD {ACCEPT_M:g} m)")
    assert line.sum() > 100 and speed.min() > SPEED_SHARE * CRUISE
    assert cut < ACCEPT_M
