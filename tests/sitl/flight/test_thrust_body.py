"""SET_ATTITUDE_TARGET's thrust_body extension (THRUST_BODY_SET): a body-frame force while the attitude is
held. Bytes against a hand-written packet; a tilted hover that does not drift; a known force that
accelerates as F / m says."""

import math
import struct

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import offboard_hover

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import POS_MODE_ACCELERATION, STATE
from tiltsitl.mavlink import wire
from tiltsitl.mavlink.framing import Packer, Parser

C = mavlink
MASK = wire.THRUST_BODY_SET | 7    # attitude and thrust_body; body rates ignored


def test_thrust_body_bytes_follow_the_base_payload():
    msg = wire.SetAttitudeTarget(5, 1, 1, MASK, [1, 0, 0, 0], 0, 0, 0, 0.5, (0.25, -0.5, -1.0))
    packet = Packer(255, 190).encode(msg)
    payload = packet[10:10 + packet[1]]
    by_hand = struct.pack("<I4f4f3B", 5, 1, 0, 0, 0, 0, 0, 0, 0.5, 1, 1, MASK) + struct.pack("<3f", 0.25, -0.5, -1.0)
    assert payload == by_hand
    (back,) = Parser().parse(packet)
    assert wire.thrust_body(back) == (0.25, -0.5, -1.0) and back.type_mask == MASK


def body_thrust(b, q, force_world_n):
    """thrust_body that makes ``force_world_n`` at attitude q: R(q)^T F / F_max."""
    f = m3.rotate_inv(np.asarray(q), np.asarray(force_world_n)) / np.float64(b.vehicle.max_thrust_n)
    return wire.SetAttitudeTarget(0, 1, 1, MASK, list(q), 0, 0, 0, 0, tuple(float(v) for v in f))


def test_a_tilted_hover_by_body_force_then_a_known_acceleration():
    b = offboard_hover(2.0, z=-3.0)
    mass, g = b.fleet.airframe.mass_kg, b.fleet.airframe.gravity_m_s2
    q = m3.quat_from_euler(math.radians(20.0), 0.0, 0.0)
    hover = body_thrust(b, q, (0.0, 0.0, -mass * g))
    b.run(3.0, each=lambda: b.send(hover))
    x = b.fleet.x[0]
    assert abs(math.degrees(m3.euler_from_quat(x[STATE["quat"]])[0]) - 20.0) < 0.5
    assert np.linalg.norm(x[STATE["vel_ned_m_s"]]) < 0.05        # the weight carried, tilted: no drift
    assert b.vehicle.position_target.pos_mode == POS_MODE_ACCELERATION
    push = body_thrust(b, q, (mass * 1.0, 0.0, -mass * g))     # 1 m/s^2 north
    t0, vx0 = b.fleet.t, float(x[STATE["vel_ned_m_s"]][0])
    b.run(2.0, each=lambda: b.send(push))
    vx = float(b.fleet.x[0][STATE["vel_ned_m_s"]][0])
    assert abs((vx - vx0) / (b.fleet.t - t0) - 1.0) < 0.05     # dv/dt = F / m


def test_thrust_body_out_of_range_is_refused():
    b = offboard_hover(1.0, z=-2.0)
    b.send(wire.SetAttitudeTarget(0, 1, 1, MASK, [1, 0, 0, 0], 0, 0, 0, 0, (0.0, 0.0, -1.5)))
    assert "thrust_body[2] -1.5 is not within -1..1" in b.texts()[-1]
    assert b.vehicle.position_target.pos_mode == 0
