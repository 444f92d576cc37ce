"""No wind-up: the baseline PID's conditional integration behind the constrained allocation.

Measured here (PID, motors limited to 600 rad/s, a constant 40 N push down that with the weight
exceeds the 44.6 N the rotors can lift, for 1 s at 100 m, then released): behind the linear
allocator the velocity integral winds to -7.6 m and the vehicle then climbs 5.9 m past its target;
behind the constrained one the integral stops at -0.13 m when the lift saturates and the vehicle
comes back to within 6 mm of the target from below, without overshoot."""

import dataclasses

import numpy as np

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base.layout import CTRL, OUT
from tiltsitl.control.inner import integrate_unless_lost

AF_600 = dataclasses.replace(airframe.load(), motor_max_rad_s=600.0)
DT = 0.001


def test_integrates_when_delivered_or_when_not_asked_to_hold():
    i, e = (1.0, -2.0, 3.0), (0.5, 0.25, -1.0)
    expect = (1.0 + DT * 0.5, -2.0 + DT * 0.25, 3.0 - DT)
    assert integrate_unless_lost(i, e, DT, (5.0, 5.0, 5.0), (5.0, 5.0, 5.0), True) == expect
    assert integrate_unless_lost(i, e, DT, (5.0, 5.0, 5.0), (0.0, 0.0, 0.0), False) == expect


def test_holds_only_the_axes_that_would_wind_further():
    i, e = (1.0, -2.0, 3.0), (0.5, 0.25, -1.0)
    # x: asked 5, got 4 (short by +1), error +0.5 would ask for more -> held
    # y: asked 5, got 6 (over by 1), error +0.25 reduces the request -> integrates
    # z: asked -5, got -4 (short by -1), error -1 would ask for more -> held
    out = integrate_unless_lost(i, e, DT, (5.0, 5.0, -5.0), (4.0, 6.0, -4.0), True)
    assert out == (1.0, -2.0 + DT * 0.25, 3.0)


def test_rounding_of_the_allocation_is_not_a_loss():
    i, e = (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
    req = (10.0, -20.0, 30.0)
    got = (10.0 * (1 + 1e-14), -20.0, 30.0 * (1 - 1e-14))
    assert integrate_unless_lost(i, e, DT, req, got, True) == (DT, DT, DT)


def pushed_down(alloc: int):
    """PID holding 100 m under a push down it cannot match for 1 s, then released; returns the
    vertical integral every 0.1 s of the push and the altitude log after the release."""
    fleet = core.Fleet.create(AF_600, {"CTL_TYPE": 1, "CTL_ALLOC": alloc, "SIM_DIST_TYPE": 2, "SIM_DIST_FZ": 40.0},
                              pos_ned_m=(0.0, 0.0, -100.0))
    sp = core.hold_setpoint((0.0, 0.0, -100.0))
    integral = []
    for k in range(10):
        fleet.advance(0.1, sp)
        assert k == 0 or fleet.out[0, OUT.saturated] == 1.0  # saturated once the fall makes it ask for more than 44.6 N
        integral.append(fleet.c[0, CTRL["pid_int_v"]][2])
    fleet.row[0, core.ROW["SIM_DIST_FZ"]] = 0.0
    z = fleet.advance(10.0, sp, log_hz=100.0)[0][:, OUT["pos_ned_m"]][:, 2]
    return np.array(integral), z


def test_constrained_allocation_stops_the_pid_winding_up():
    held, z_held = pushed_down(1)
    wound, z_wound = pushed_down(0)
    assert np.all(held[1:] == held[1])           # held from 0.2 s on
    assert abs(wound[-1]) > 20 * abs(held[-1])    # the linear allocator's PID keeps integrating
    assert -100.0 - z_wound.min() > 3.0           # ... and pays for it with metres of overshoot
    assert -100.0 - z_held.min() < 0.01           # held: back without climbing past the target
    assert abs(z_held[-1] + 100.0) < 0.01
