"""The uploaded fence joins the GF_* fence: mission items, offboard targets and go-to places in a
forbidden zone are refused, and a vehicle that flies out of an inclusion zone gets GF_ACTION."""

import math

import pytest
from mission_support import Client, fence_plan, item, lat_e7, lon_e7
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import offboard_hover, position_target, velocity_target

from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight.plan_fence import Zones, inside_polygon

C = mavlink


def test_inside_polygon_by_hand_on_a_concave_shape():
    """An L: the square (0..2, 0..2) without its (1..2, 1..2) corner."""
    ell = ((0.0, 0.0), (2.0, 0.0), (2.0, 1.0), (1.0, 1.0), (1.0, 2.0), (0.0, 2.0))
    assert inside_polygon((0.5, 0.5), ell) and inside_polygon((1.5, 0.5), ell) and inside_polygon((0.5, 1.5), ell)
    assert not inside_polygon((1.5, 1.5), ell) and not inside_polygon((3.0, 0.5), ell)
    assert not inside_polygon((-0.1, 1.0), ell)
    zones = Zones(polygons=((True, ell),), circles=((False, (0.5, 0.5), 0.2),))
    assert zones.breach((0.5, 0.5, -1)) == "inside exclusion circle 1"
    assert zones.breach((1.5, 1.5, -1)) == "outside inclusion polygon 1"
    assert zones.breach((1.5, 0.5, -1)) is None


def fenced_hover():
    b = offboard_hover(2.0, z=-2.0)
    ack, _ = Client(b).upload(fence_plan(), 1)   # 20 m square about home, exclusion circle r 2 m at 5 m east
    assert ack.type == C.MAV_MISSION_ACCEPTED
    return b


def test_targets_and_items_in_a_forbidden_zone_are_refused():
    b = fenced_hover()
    b.send(position_target(0.0, 5.0, -2.0))
    assert "x, y inside exclusion circle 1 of the uploaded fence" in b.texts()[-1]
    b.send(position_target(15.0, 0.0, -2.0))     # (its text is held back: one per field and 5 s)
    assert b.autopilot.rejected_setpoints == 2
    assert b.vehicle.position_target.pos_ned_m == (0.0, 0.0, -2.0)   # the last good one kept
    ack, _ = Client(b).upload([item(0, C.MAV_CMD_NAV_WAYPOINT, 0.0, 5.0, 2.0)])
    assert ack.type == C.MAV_MISSION_INVALID_PARAM5_X and "exclusion circle" in b.texts()[-1]
    ack, _ = Client(b).upload([item(0, C.MAV_CMD_NAV_WAYPOINT, 15.0, 0.0, 2.0)])
    assert ack.type == C.MAV_MISSION_INVALID_PARAM5_X and "outside inclusion polygon 1" in b.texts()[-1]
    msg = C.MAVLink_command_int_message(1, 1, C.MAV_FRAME_GLOBAL_INT, C.MAV_CMD_DO_REPOSITION, 0, 0, -1, 0, 0,
                                        math.nan, lat_e7(0.0), lon_e7(5.0), 490.0)
    (ack,) = [m for m in b.send(msg) if m.get_type() == "COMMAND_ACK"]
    assert ack.result == C.MAV_RESULT_DENIED


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_flying_out_of_the_inclusion_polygon_takes_gf_action():
    b = fenced_hover()
    b.run(12.0, each=lambda: b.send(velocity_target(2.0, 0.0, 0.0)) if b.vehicle.mode == modes.OFFBOARD else None)
    assert b.vehicle.mode == modes.HOLD
    assert any("Geofence breached: outside inclusion polygon 1: HOLD" in t for t in b.texts())
    assert 9.9 < b.pos_ned_m[0] < 12.0   # held near where it crossed the edge at 10 m
