"""SET_ATTITUDE_TARGET with a scalar thrust and no positions streaming flies as PX4's multicopter attitude
offboard: a collective force along -z of the body, MPC_THR_HOVER carrying the weight. Closed forms on the
Bench: thrust MPC_THR_HOVER + 0.1 climbs at g ((h + 0.1) / h - 1), the hover thrust keeps the vertical
speed (and holds the height once the climb is taken out), a roll with the weight carried accelerates at
g tan(roll); positions streaming, or THROTTLE_IGNORE, keep the fully actuated rule; a thrust out of 0..1 is
refused."""

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, position_target

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT, POS_MODE_ACCELERATION, POS_MODE_POSITION
from tiltsitl.base.params import BY_NAME
from tiltsitl.mavlink import modes

C = mavlink
ATTITUDE_ONLY = 7            # MAVSDK set_attitude: body rates ignored, the thrust used
THROTTLE_IGNORE = C.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE


def attitude(roll_deg=0.0, thrust=0.5, mask=ATTITUDE_ONLY):
    q = m3.quat_from_euler(math.radians(roll_deg), 0.0, 0.0)
    return C.MAVLink_set_attitude_target_message(0, 1, 1, mask, list(q), 0, 0, 0, thrust)


def vel(b):
    return b.fleet.out[0][OUT.vel_ned_m_s:OUT.vel_ned_m_s + 3].copy()


def stream(b, seconds, msg):
    b.run(seconds, each=lambda: b.send(msg))


def acceleration(b, seconds, msg):
    """The mean acceleration (world NED) over ``seconds`` of streaming ``msg``."""
    v0, t0 = vel(b), b.fleet.t
    stream(b, seconds, msg)
    return (vel(b) - v0) / (b.fleet.t - t0)


CLIMB = BY_NAME["MPC_THR_HOVER"].default + 0.1   # 0.7 with PX4 SITL's MPC_THR_HOVER 0.6


def in_attitude_offboard(thrust):
    b = Bench()
    b.send(attitude(thrust=thrust))
    assert b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == C.MAV_RESULT_ACCEPTED
    assert b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_OFFBOARD)[0].result == C.MAV_RESULT_ACCEPTED
    return b


def test_thrust_above_hover_climbs_from_the_ground_and_hover_keeps_the_vertical_speed():
    b = in_attitude_offboard(CLIMB)
    g, hover = b.fleet.airframe.gravity_m_s2, b.store.get("MPC_THR_HOVER")
    stream(b, 1.0, attitude(thrust=CLIMB))                  # lift off
    assert -b.pos_ned_m[2] > 0.3 and b.vehicle.position_target.pos_mode == POS_MODE_ACCELERATION
    acc = acceleration(b, 1.0, attitude(thrust=CLIMB))
    assert abs(-acc[2] - g * (CLIMB / hover - 1.0)) < 0.03 and np.abs(acc[:2]).max() < 0.01
    acc = acceleration(b, 2.0, attitude(thrust=hover))   # the weight carried: the climb goes on, unchanged
    assert np.abs(acc).max() < 0.01 and vel(b)[2] < -1.0


def test_a_roll_with_the_weight_carried_accelerates_at_g_tan_roll():
    b = in_attitude_offboard(CLIMB)
    g, hover = b.fleet.airframe.gravity_m_s2, b.store.get("MPC_THR_HOVER")
    stream(b, 1.5, attitude(thrust=CLIMB))
    roll = 10.0
    carried = attitude(roll, hover / math.cos(math.radians(roll)))
    stream(b, 2.5, carried)                               # the body rolls to 10 deg (the loop's lag)
    assert abs(math.degrees(m3.euler_from_quat(b.fleet.out[0][OUT.quat:OUT.quat + 4])[0]) - roll) < 0.5
    acc = acceleration(b, 1.0, carried)
    assert abs(acc[1] - g * math.tan(math.radians(roll))) < 0.03     # east: a right roll
    assert abs(acc[0]) < 0.01 and abs(acc[2]) < 0.01


def test_positions_streaming_or_throttle_ignore_keep_the_fully_actuated_rule():
    b = Bench()
    b.send(position_target(0, 0, -2))
    b.command(C.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(C.MAV_CMD_DO_SET_MODE, 1, modes.MAIN_OFFBOARD)
    both = lambda: (b.send(position_target(0, 0, -2)), b.send(attitude(10.0, thrust=0.9)))  # noqa: E731
    b.run(4.0, each=both)
    assert b.vehicle.position_target.pos_mode == POS_MODE_POSITION
    np.testing.assert_allclose(b.pos_ned_m, (0, 0, -2), atol=0.02)  # tilted 10 deg, thrust 0.9: it holds
    stream(b, 2.0, attitude(10.0, thrust=0.9, mask=ATTITUDE_ONLY | THROTTLE_IGNORE))
    assert b.vehicle.position_target.pos_mode == POS_MODE_POSITION
    np.testing.assert_allclose(b.pos_ned_m, (0, 0, -2), atol=0.02)


def test_a_thrust_out_of_range_is_refused_and_changes_nothing():
    b = in_attitude_offboard(0.5)
    before = b.vehicle.position_target
    b.send(attitude(thrust=1.5))
    assert b.vehicle.position_target is before
    assert any("SET_ATTITUDE_TARGET rejected: thrust 1.5 is not within 0..1" in t for t in b.texts())


def test_up_then_as_much_down_then_the_hover_thrust_holds_the_height():
    b = in_attitude_offboard(CLIMB)
    hover = b.store.get("MPC_THR_HOVER")
    stream(b, 2.0, attitude(thrust=CLIMB))                  # from rest: +g/5 for 2 s ...
    stream(b, 2.0, attitude(thrust=2 * hover - CLIMB))      # ... then -g/5 for 2 s: the climb gone
    z0 = float(b.pos_ned_m[2])
    stream(b, 2.0, attitude(thrust=hover))
    assert abs(b.pos_ned_m[2] - z0) < 0.02 and abs(vel(b)[2]) < 0.01
