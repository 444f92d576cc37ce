"""The simulator's reset command: a flown run starts where and as its headless twin does."""

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench

from tiltsitl import core
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import CTRL, OUT
from tiltsitl.mavlink.wire import RESET_POSE_COMMAND


def test_reset_puts_the_vehicle_at_rest_at_the_pose_and_restarts_the_disturbance_clock():
    b = Bench(SIM_DIST_TYPE=1)
    b.run(1.5)
    t_reset = b.fleet.t
    ack, _ = b.command(RESET_POSE_COMMAND, 1.0, -2.0, -3.0, 10.0, 0.0, 20.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert ack.result_param2 == round(t_reset * 1000)
    x = b.fleet.x[0]
    np.testing.assert_allclose(x[core.STATE["pos_ned_m"]], [1.0, -2.0, -3.0])
    np.testing.assert_allclose(x[core.STATE["quat"]], m3.quat_from_euler(math.radians(10), 0, math.radians(20)))
    np.testing.assert_allclose(x[core.STATE["vel_ned_m_s"]], 0.0)
    assert np.all(b.fleet.c[0, CTRL["eso_f_z2"]] == 0.0)
    b.step(1)
    # eq. (55) at disturbance time 0: F/m = [2, 3, 2]
    np.testing.assert_allclose(b.fleet.out[0, core.OUT["dist_force_ned_n"]] / b.fleet.airframe.mass_kg,
                               [2.0, 3.0, 2.0], atol=0.01)
    assert b.fleet.t > t_reset  # the clock ran on


def test_reset_refuses_a_pose_underground():
    b = Bench()
    ack, _ = b.command(RESET_POSE_COMMAND, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    assert ack.result == mavlink.MAV_RESULT_DENIED
    assert any("Reset denied" in t for t in b.texts())


def test_a_reset_soon_after_the_start_keeps_the_estimate_at_the_new_pose_with_delayed_sensors():
    """With the GNSS preset's 110 ms measurement delay, a reset 20 ms after the start: the fixes taken before
    it (at the old place, 50 m away) are never used, so the estimate stays at the new pose (it was pulled
    7.5 m back when the reset left the estimate's step at the start's)."""
    b = Bench(SIM_SENS_PRESET=2)
    b.run(0.02)
    ack, _ = b.command(RESET_POSE_COMMAND, 30.0, 40.0, 0.0, 0.0, 0.0, 90.0)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    worst = 0.0
    for _ in range(50):   # 0.5 s: past the delay and its replays
        b.run(0.01)
        est = b.fleet.out[0][OUT["est_pos_ned_m"]]
        worst = max(worst, float(np.linalg.norm(est - [30.0, 40.0, 0.0])))
    assert worst < 0.05   # the sensor noise's share only
