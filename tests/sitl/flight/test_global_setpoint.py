"""SET_POSITION_TARGET_GLOBAL_INT in OFFBOARD: flown to, and reported back by GLOBAL_POSITION_INT with the
same degE7 it was sent (one flat-earth conversion, both ways); bad frames and places refused."""

import numpy as np
import pytest
from mission_support import HOME, lat_e7, lon_e7
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import offboard_hover

C = mavlink
POSITION_YAW = 2552   # position and yaw valid (MAVSDK's set_position_global uses the same mask)


def global_target(north, east, alt, frame=C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, lat=None):
    return C.MAVLink_set_position_target_global_int_message(
        0, 1, 1, frame, POSITION_YAW, lat_e7(north) if lat is None else lat, lon_e7(east), alt, 0, 0, 0, 0, 0, 0,
        0.0, 0.0)


@pytest.mark.slow(4)   # seconds on an idle machine: make test-slow
def test_a_global_target_is_flown_and_read_back_in_the_same_degrees():
    b = offboard_hover(1.0, z=-2.0)
    b.run(10.0, each=lambda: b.send(global_target(3.0, -2.0, 4.0)))
    assert np.allclose(b.pos_ned_m, [3.0, -2.0, -4.0], atol=0.01)
    gpi = [m for m in b.read() if m.get_type() == "GLOBAL_POSITION_INT"][-1]
    assert abs(gpi.lat - lat_e7(3.0)) <= 1 and abs(gpi.lon - lon_e7(-2.0)) <= 1 and abs(gpi.relative_alt - 4000) <= 10
    b.run(8.0, each=lambda: b.send(global_target(0.0, 0.0, HOME.alt_m + 3.0, C.MAV_FRAME_GLOBAL_INT)))
    assert np.allclose(b.pos_ned_m, [0.0, 0.0, -3.0], atol=0.01)   # GLOBAL_INT: above mean sea level


def test_bad_global_targets_are_refused_and_the_last_good_one_kept():
    b = offboard_hover(1.0, z=-2.0, GF_MAX_HOR_DIST=100.0)   # a fence (PX4's default: none)
    b.send(global_target(1.0, 0.0, 2.0, frame=C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT))
    assert "SET_POSITION_TARGET_GLOBAL_INT rejected: coordinate_frame 11" in b.texts()[-1]
    b.send(global_target(1.0, 0.0, 2.0, lat=95 * 10 ** 7))
    assert "lat_int/lon_int 95" in b.texts()[-1]
    b.send(global_target(150.0, 0.0, 2.0))
    assert "GF_MAX_HOR_DIST" in b.texts()[-1]
    assert b.vehicle.position_target.pos_ned_m == (0.0, 0.0, -2.0)
