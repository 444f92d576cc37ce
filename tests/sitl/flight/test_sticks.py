"""MANUAL_CONTROL in POSCTL: PX4's stick mapping (speed, climb, yaw rate, deadzone), the position held when
the sticks are let go, the extra axes s and t tilting the body while the position holds, the loss of
the sticks, and bad values refused."""

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import STATE
from tiltsitl.mavlink import modes

pytestmark = pytest.mark.slow(30)  # about 30 s on an idle machine: started early in a parallel run

C = mavlink


def sticks(x=0, y=0, z=500, r=0, s=0, t=0, ext=0, target=1):
    return C.MAVLink_manual_control_message(target, x, y, z, r, 0, 0, ext, s, t)


def euler_deg(b):
    return np.degrees(m3.euler_from_quat(b.fleet.x[0][STATE["quat"]]))


def in_posctl():
    b = Bench()
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(C.MAV_CMD_NAV_TAKEOFF)
    b.run(5.0)
    b.send(sticks())
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_POSCTL)[0].result == C.MAV_RESULT_ACCEPTED
    return b


def hold_sticks(b, seconds, **axes):
    b.run(seconds, each=lambda: b.send(sticks(**axes)))


def test_posctl_needs_sticks():
    b = Bench()
    ack, _ = b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_POSCTL)
    assert ack.result == C.MAV_RESULT_TEMPORARILY_REJECTED and "no MANUAL_CONTROL" in b.texts()[-1]


def test_centred_sticks_hold_and_full_forward_flies_at_mpc_vel_manual_then_stops_where_let_go():
    b = in_posctl()
    start = b.pos_ned_m.copy()
    hold_sticks(b, 2.0)
    assert np.linalg.norm(b.pos_ned_m - start) < 0.01
    hold_sticks(b, 2.0, x=1000)                          # full forward, heading north
    hold_sticks(b, 6.0)
    v = b.store.get("MPC_VEL_MANUAL")
    assert abs(b.pos_ned_m[0] - start[0] - 2.0 * v) < 0.05 and abs(b.pos_ned_m[1] - start[1]) < 0.01
    hold_sticks(b, 2.0, z=1000)                          # full throttle: climb at MPC_Z_V_AUTO_UP
    hold_sticks(b, 4.0)
    assert abs(-b.pos_ned_m[2] - 2.5 - 2.0 * b.store.get("MPC_Z_V_AUTO_UP")) < 0.05


def test_yaw_stick_turns_at_its_rate_past_the_deadzone():
    b = in_posctl()
    hold_sticks(b, 2.0, r=500)
    hold_sticks(b, 2.0)
    dz = b.store.get("MPC_HOLD_DZ")
    expected = 2.0 * (0.5 - dz) / (1.0 - dz) * b.store.get("MPC_MAN_Y_MAX")
    assert abs(euler_deg(b)[2] - expected) < 1.0
    hold_sticks(b, 1.0, x=50)                   # within the deadzone: nothing moves
    assert np.linalg.norm(b.fleet.x[0][STATE["vel_ned_m_s"]]) < 0.01


def test_the_extra_axes_tilt_the_body_while_the_position_holds():
    b = in_posctl()
    start = b.pos_ned_m.copy()
    hold_sticks(b, 3.0, s=500, t=-1000, ext=3)           # pitch-only half, roll-only full left
    limit = b.store.get("MIS_TILT_MAX")
    roll, pitch, _ = euler_deg(b)
    assert abs(pitch - 0.5 * limit) < 0.5 and abs(roll + limit) < 0.5
    assert np.linalg.norm(b.pos_ned_m - start) < 0.05
    hold_sticks(b, 3.0, s=500, t=-1000, ext=0)           # the bits clear: s and t are not used
    assert np.abs(euler_deg(b)[:2]).max() < 0.5


def test_lost_sticks_hold_and_bad_values_are_refused():
    b = in_posctl()
    hold_sticks(b, 0.3, x=1000)
    b.run(3.0)
    at = b.pos_ned_m.copy()
    b.run(1.0)
    assert np.linalg.norm(b.pos_ned_m - at) < 0.01
    assert any("Manual control lost" in t for t in b.texts())
    b.send(sticks(x=1500))
    assert "MANUAL_CONTROL rejected: x 1500 is outside -1000..1000" in b.texts()[-1]
    b.send(sticks(z=-10))
    assert "z -10 is outside 0..1000" in b.texts()[-1]
    kept = b.vehicle.sticks.input
    b.send(sticks(x=-1000, target=9))                    # another vehicle's: ignored
    assert b.vehicle.sticks.input is kept
