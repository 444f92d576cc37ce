"""Mission helpers the mission, navigator, payload, fence and MAVSDK mission tests share: places around
PX4 SITL's home in degE7 and degrees, MISSION_ITEM_INT builders, a ground station that uploads and downloads
through a Bench vehicle's autopilot (no sockets), a Bench vehicle started in AUTO.MISSION and stepped until
done. Beside ``sitl_support`` in the tests' root, so each test
folder imports it."""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink
from sitl_support import GCS_COMPONENT, GCS_SYSTEM, Bench

from tiltsitl.base import geodesy
from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.framing import Packer, Parser

C = mavlink
HOME = geodesy.Home()
REL = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
NAN = math.nan
M_PER_DEG_LAT = math.radians(1.0) * geodesy.EARTH_RADIUS_M


def lat_e7(north_m):
    return round((HOME.lat_deg + north_m / M_PER_DEG_LAT) * 1e7)


def lon_e7(east_m):
    return round((HOME.lon_deg + east_m / (M_PER_DEG_LAT * math.cos(math.radians(HOME.lat_deg)))) * 1e7)


def item(seq, command=C.MAV_CMD_NAV_WAYPOINT, north=0.0, east=0.0, z=3.0, p=(0.0, 0.0, 0.0, NAN), frame=REL,
         mission_type=0, x=None, y=None):
    return C.MAVLink_mission_item_int_message(1, 1, seq, frame, command, 0, 1, *p,
                                              lat_e7(north) if x is None else x, lon_e7(east) if y is None else y,
                                              z, mission_type)


class Client:
    """A ground station of its own ids talking to a Bench vehicle."""

    def __init__(self, bench, system=GCS_SYSTEM, component=GCS_COMPONENT):
        self.b, self.ids = bench, (system, component)
        self._packer = Packer(system, component)

    def send(self, msg):
        (decoded,) = Parser().parse(self._packer.encode(msg))
        self.b.autopilot.handle(decoded, self.b.channel)
        return [m for m in self.b.read() if m.get_type().startswith("MISSION") and m.get_type() != "MISSION_CURRENT"]

    def upload(self, items, mission_type=0):
        """The whole upload as a client runs it; returns the final MISSION_ACK and the requests seen."""
        replies = self.send(C.MAVLink_mission_count_message(1, 1, len(items), mission_type))
        requests = []
        while replies and replies[-1].get_type() == "MISSION_REQUEST_INT":
            req = replies[-1]
            requests.append(req)
            assert (req.target_system, req.target_component) == self.ids
            replies = self.send(items[req.seq])
        (ack,) = replies
        assert ack.get_type() == "MISSION_ACK" and (ack.target_system, ack.target_component) == self.ids
        return ack, requests

    def download(self, mission_type=0, request=C.MAVLink_mission_request_int_message):
        (count,) = self.send(C.MAVLink_mission_request_list_message(1, 1, mission_type))
        items = [self.send(request(1, 1, seq, mission_type))[0] for seq in range(count.count)]
        self.send(C.MAVLink_mission_ack_message(1, 1, C.MAV_MISSION_ACCEPTED, mission_type))
        return count, items


def fence_plan():
    """A 20 m square inclusion polygon around home and a 2 m exclusion circle 5 m east."""
    corners = [(10, 10), (10, -10), (-10, -10), (-10, 10)]
    poly = [item(i, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n, e, 0.0, (4, 0, 0, 0), C.MAV_FRAME_GLOBAL_INT, 1)
            for i, (n, e) in enumerate(corners)]
    return poly + [item(4, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 0.0, 5.0, 0.0, (2.0, 0, 0, 0),
                        C.MAV_FRAME_GLOBAL_INT, 1)]


MISSION_FRAME = C.MAV_FRAME_MISSION
ACCEPTED = C.MAV_RESULT_ACCEPTED


def do(seq, command, *p):
    """A DO_/CONDITION_ item (no place) in MAVSDK's frame for them."""
    p = tuple(p) + (0.0,) * (4 - len(p))
    return item(seq, command, p=p, frame=MISSION_FRAME, x=0, y=0, z=0.0)


def numbered(items):
    for i, it in enumerate(items):
        it.seq = i
    return items


def start(items, **params):
    """A vehicle on the ground with ``items`` on board, in AUTO.MISSION, then armed (QGC's PX4 flow)."""
    b = Bench(**params)
    ack, _ = Client(b).upload(numbered(items))
    assert ack.type == C.MAV_MISSION_ACCEPTED, b.texts()
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_AUTO, modes.SUB_AUTO_MISSION)[0].result == ACCEPTED
    assert b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == ACCEPTED
    return b


def fly(b, max_s, until=lambda b: not b.vehicle.armed):
    """Step until ``until(b)``; samples of (t, current item, position, velocity, quaternion, saturated)."""
    o = OUT
    rows = []
    end = b.fleet.t + max_s
    while b.fleet.t < end and not until(b):
        b.step()
        out = b.fleet.out[0]
        rows.append((b.fleet.t, b.vehicle.auto.mission.current, out[o.pos_ned_m:o.pos_ned_m + 3].copy(),
                     out[o.vel_ned_m_s:o.vel_ned_m_s + 3].copy(), out[o.quat:o.quat + 4].copy(), out[o.saturated]))
    assert until(b), f"not done in {max_s} s: {b.texts()[-3:]}"
    return rows


def reached(b):
    b.read()
    return [m.seq for m in b.inbox if m.get_type() == "MISSION_ITEM_REACHED"]
