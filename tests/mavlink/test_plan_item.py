"""The one flight-plan item model (tiltsitl/mavlink/plan_item.py): its frame tables against the MAVLink common
dialect's own MAV_FRAME descriptions, the MISSION_ITEM / MISSION_ITEM_INT scaling as the message's field
description states it, and ``place_ned`` against the flat-earth map run the other way."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as C

from tiltsitl.base import geodesy
from tiltsitl.mavlink import plan_item as pi
from tiltsitl.mavlink.plan_item import PlanItem, place_ned

HOME = geodesy.Home()
FRAMES = {k: e for k, e in C.enums["MAV_FRAME"].items() if e.name != "MAV_FRAME_ENUM_END"}


def spec_class(entry) -> str:
    """global / local / mission / reserved, read from the dialect's name and description of the frame (not from
    the tables under test): a WGS84 frame is global, a frame in metres about an origin or the body is local."""
    text = entry.description.lower()
    if "reserved" in entry.name.lower():
        return "reserved"
    if "not a coordinate frame" in text:
        return "mission"
    if "wgs84" in text:
        return "global"
    if any(w in text for w in ("local", "body", "frd", "same as mav_frame_")):
        return "local"
    return "unknown"


def test_every_frame_of_the_dialect_is_classed_as_its_description_says():
    want = {k: spec_class(e) for k, e in FRAMES.items()}
    assert "unknown" not in want.values(), {FRAMES[k].name: c for k, c in want.items()}
    got = {k: "global" if k in pi.GLOBAL_FRAMES else "local" if k in pi.LOCAL_FRAMES
           else "mission" if k == C.MAV_FRAME_MISSION else "reserved" for k in FRAMES}
    assert got == want, {FRAMES[k].name: (got[k], want[k]) for k in FRAMES if got[k] != want[k]}
    # the altitude reference, from the description: MSL, home, terrain (AGL)
    for k in pi.GLOBAL_FRAMES:
        d = FRAMES[k].description
        ref = pi.AMSL if "mean sea level" in d else pi.ABOVE_HOME if "home position" in d else pi.ABOVE_TERRAIN
        assert pi.GLOBAL_FRAMES[k] == ref and (ref != pi.ABOVE_TERRAIN or "AGL" in d), FRAMES[k].name


@pytest.mark.parametrize("frame", [*pi.LOCAL_FRAMES, *pi.GLOBAL_FRAMES, C.MAV_FRAME_MISSION])
def test_legacy_float_x_y_scale_as_mission_item_int_says(frame):
    """MISSION_ITEM_INT.x: "local: x position in meters * 1e4, global: latitude in degrees * 10^7": a float item
    of 1.2345 (m or deg) becomes 12345 or 12345000; back to float it is the same number."""
    msg = C.MAVLink_mission_item_message(1, 1, 0, frame, C.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, math.nan,
                                         1.2345, -2.5, 7.0, 0)
    it = PlanItem.from_float(msg)
    scale = 1e4 if frame in pi.LOCAL_FRAMES else 1e7
    assert (it.x, it.y, it.z) == (round(1.2345 * scale), round(-2.5 * scale), 7.0)
    back = it.to_float(0, (1, 1), 0)
    assert (back.x, back.y) == (pytest.approx(1.2345, abs=1e-6), -2.5)
    assert PlanItem.from_int(it.to_int(0, (1, 1), 0)) == it


def test_a_local_item_of_300_m_fits_the_integer_form_and_a_non_finite_one_is_refused():
    # 300 m x 1e4 fits an int32; read as degrees (x 1e7) it would not
    msg = C.MAVLink_mission_item_message(1, 1, 0, C.MAV_FRAME_LOCAL_ENU, 16, 0, 1, 0, 0, 0, 0, 300.0, 0.0, 0.0, 0)
    assert PlanItem.from_float(msg).x == 3_000_000
    for bad in (math.inf, math.nan, 1e6):
        msg.x = bad
        with pytest.raises(ValueError):
            PlanItem.from_float(msg)


def test_place_ned_of_a_global_item_comes_back_through_the_geodetic_map():
    n0, e0, up = 30.0, -40.0, 12.0
    lat, lon, alt = geodesy.ned_to_geodetic([n0, e0, -up], HOME)
    rel = PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, (0, 0, 0, 0), round(float(lat) * 1e7),
                   round(float(lon) * 1e7), up)
    msl = PlanItem(C.MAV_FRAME_GLOBAL_INT, 16, (0, 0, 0, 0), rel.x, rel.y, float(alt))
    for it in (rel, msl):
        n, e, d = place_ned(it, HOME)
        assert (n, e, d) == (pytest.approx(n0, abs=0.01), pytest.approx(e0, abs=0.01), pytest.approx(-up))
    assert place_ned(PlanItem(C.MAV_FRAME_LOCAL_NED, 16, (0, 0, 0, 0), 12345, -20000, -4.0), HOME) == (1.2345, -2.0, -4.0)


@pytest.mark.parametrize("frame", [C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT, C.MAV_FRAME_BODY_FRD,
                                   C.MAV_FRAME_LOCAL_OFFSET_NED, C.MAV_FRAME_MISSION])
def test_place_ned_refuses_a_frame_it_cannot_place(frame):
    with pytest.raises(ValueError, match="no place"):
        place_ned(PlanItem(frame, 16, (0, 0, 0, 0), 1, 1, 0.0), HOME)


def test_here_is_a_global_item_at_latitude_and_longitude_zero():
    assert PlanItem(C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 22, (0, 0, 0, 0), 0, 0, 5.0).here
    assert not PlanItem(C.MAV_FRAME_LOCAL_NED, 22, (0, 0, 0, 0), 0, 0, -5.0).here
