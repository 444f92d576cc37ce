"""The geofence (PX4's GF_ACTION, GF_MAX_HOR_DIST, GF_MAX_VER_DIST): setpoints, takeoffs and resets beyond
it are refused, and a vehicle that leaves it anyway gets GF_ACTION, said once per breach."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, offboard_hover, position_target, velocity_target

from tiltsitl.base.layout import POS_MODE_POSITION, POS_MODE_VELOCITY, STATE
from tiltsitl.base.params import BY_NAME, ParamError
from tiltsitl.mavlink import modes, wire
from tiltsitl.mavlink.wire import RESET_POSE_COMMAND
from tiltsitl.sitl.flight import geofence
from tiltsitl.sitl.flight.geofence import Fence
from tiltsitl.sitl.flight.setpoints import PositionTarget, SetpointError

NAN = math.nan
ACCEPTED, DENIED = mavlink.MAV_RESULT_ACCEPTED, mavlink.MAV_RESULT_DENIED
FENCE = Fence(geofence.HOLD, 10.0, 5.0)


class Params(dict):
    get = dict.__getitem__


def params(action=geofence.HOLD, hor=10.0, ver=5.0):
    return Params(GF_ACTION=action, GF_MAX_HOR_DIST=hor, GF_MAX_VER_DIST=ver)


def target(pos, mode=POS_MODE_POSITION):
    return PositionTarget(mode, pos, (0.0,) * 3, (0.0,) * 3, 0.0, 0.0, 0.0)


def test_the_registry_has_px4s_geofence_parameters_off_by_default_as_in_px4_and_0_disables():
    assert (BY_NAME["GF_ACTION"].default, BY_NAME["GF_MAX_HOR_DIST"].default, BY_NAME["GF_MAX_VER_DIST"].default) \
        == (geofence.HOLD, 0.0, 0.0)   # PX4 navigator/geofence_params.c
    for name in ("GF_MAX_HOR_DIST", "GF_MAX_VER_DIST", "GF_ACTION"):
        assert BY_NAME[name].check(0) == 0.0 and not BY_NAME[name].in_row
    with pytest.raises(ParamError):
        BY_NAME["GF_ACTION"].check(6)


@pytest.mark.parametrize("pos, breach", [
    ((6.0, 8.0, -1.0), None),                                  # 10 m from home: on the fence is inside
    ((6.0, 8.1, -1.0), ("x, y", "10.1 m from home, beyond GF_MAX_HOR_DIST 10 m")),
    ((0.0, 0.0, -5.5), ("z", "5.5 m above home, beyond GF_MAX_VER_DIST 5 m")),
    ((0.0, 0.0, 50.0), None),                                  # below home is the ground's business
])
def test_the_fence_is_a_cylinder_around_home(pos, breach):
    assert FENCE.breach(pos) == breach


@pytest.mark.parametrize("fence", [Fence(geofence.NONE, 10.0, 5.0), Fence(geofence.HOLD, 0.0, 0.0)])
def test_gf_action_0_or_both_limits_0_disable_it(fence):
    assert not fence.enabled and fence.breach((1e3, 0.0, -1e3)) is None


def test_only_the_disabled_side_is_open():
    assert Fence(geofence.HOLD, 0.0, 5.0).breach((1e3, 0.0, -1.0)) is None
    assert Fence(geofence.HOLD, 10.0, 0.0).breach((0.0, 0.0, -1e3)) is None


def test_position_targets_beyond_are_refused_naming_the_fields_velocity_targets_are_not_checked():
    with pytest.raises(SetpointError, match="x, y 20.0 m from home") as e:
        geofence.check_target(target((20.0, 0.0, -1.0)), params())
    assert e.value.field == "x, y"
    with pytest.raises(SetpointError, match="z 6.0 m above home"):
        geofence.check_target(target((0.0, 0.0, -6.0)), params())
    geofence.check_target(target((5.0, 5.0, -4.0)), params())
    geofence.check_target(target((NAN,) * 3, POS_MODE_VELOCITY), params())
    geofence.check_target(target((20.0, 0.0, -1.0)), params(action=geofence.NONE))


def test_takeoff_and_reset_refusals():
    assert geofence.takeoff_refusal(4.0, params()) is None
    assert "GF_MAX_VER_DIST 5 m" in geofence.takeoff_refusal(6.0, params())
    assert "altitude inf" in geofence.takeoff_refusal(math.inf, params())
    assert geofence.position_refusal((1.0, 2.0, -3.0), params()) is None
    assert "GF_MAX_HOR_DIST" in geofence.position_refusal((11.0, 0.0, -3.0), params())
    assert "sanity limit" in geofence.position_refusal((1e38, 0.0, -3.0), params(action=geofence.NONE))
    assert "sanity limit" in geofence.position_refusal((NAN, 0.0, -3.0), params(action=geofence.NONE))


def test_the_monitor_acts_once_per_breach_and_only_in_flight():
    m = geofence.Monitor()
    p = params()
    assert m.update((1.0, 0.0, -1.0), p) is None
    action, text = m.update((11.0, 0.0, -1.0), p)
    assert action == geofence.HOLD and text == "Geofence breached: 11.0 m from home, beyond GF_MAX_HOR_DIST 10 m: HOLD"
    assert m.update((12.0, 0.0, -1.0), p) is None          # still out: said once
    assert m.update((11.5, 0.0, -1.0), p) is None
    assert m.update((13.1, 0.0, -1.0), p)[0] == geofence.HOLD   # RETRIGGER_M farther out: again
    assert m.update((14.0, 0.0, -1.0), p) is None
    assert m.update((9.0, 0.0, -1.0), p) is None           # back in: re-armed
    assert m.update((0.0, 0.0, -6.0), p)[0] == geofence.HOLD
    assert geofence.Monitor().update((20.0, 0.0, 0.0), p, flying=False) is None


# --- on the vehicle ---------------------------------------------------------------------------------

def test_a_setpoint_beyond_the_fence_is_refused_on_the_vehicle_and_accepted_with_the_fence_off():
    b = offboard_hover(2.0, GF_MAX_HOR_DIST=3.0)
    before = b.vehicle.position_target
    b.send(position_target(4.0, 0.0, -1.0))
    assert b.vehicle.position_target is before
    assert any("SET_POSITION_TARGET_LOCAL_NED rejected: x, y 4.0 m from home, beyond GF_MAX_HOR_DIST 3 m" in t
               for t in b.texts())
    b.send(wire.param_set(1, 1, "GF_ACTION", 0))
    b.send(position_target(4.0, 0.0, -1.0))
    assert b.vehicle.position_target.pos_ned_m == (4.0, 0.0, -1.0)


@pytest.mark.parametrize("action, mode, armed", [
    (geofence.WARN, modes.OFFBOARD, True),
    (geofence.HOLD, modes.HOLD, True),
    (geofence.RETURN, modes.RTL, True),
    (geofence.TERMINATE, modes.OFFBOARD, False),
    (geofence.LAND, modes.LAND, True),
])
@pytest.mark.slow(8)   # seconds on an idle machine: make test-slow
def test_a_vehicle_flown_out_by_velocity_gets_gf_action_once(action, mode, armed):
    b = offboard_hover(2.0, GF_MAX_HOR_DIST=3.0, GF_ACTION=action)
    b.read()

    def out():
        b.send(velocity_target(1.0, 0.0, 0.0))
    while b.fleet.t < 10.0 and not any(t.startswith("Geofence") for t in b.texts()):
        b.run(0.01, each=out)
    assert (b.vehicle.mode, b.vehicle.armed) == (mode, armed)
    b.run(1.0, each=out)   # (less than RETRIGGER_M farther out at 1 m/s)
    breaches = [t for t in b.texts() if t.startswith("Geofence breached")]
    assert breaches == [f"Geofence breached: 3.0 m from home, beyond GF_MAX_HOR_DIST 3 m: "
                        f"{geofence.ACTION_NAMES[action]}"]
    if action == geofence.HOLD:   # it stops there; flown on out in OFFBOARD, it is stopped again
        b.run(1.0, each=out)
        assert 3.0 < b.pos_ned_m[0] < 3.3 and np.linalg.norm(b.fleet.x[0, STATE["vel_ned_m_s"]]) < 0.05
        b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD)
        b.run(4.0, each=out)
        assert b.vehicle.mode == modes.HOLD and b.pos_ned_m[0] < 3.0 + geofence.RETRIGGER_M + 0.5


def test_a_takeoff_climbing_through_the_fence_is_stopped_there():
    b = Bench(GF_MAX_VER_DIST=2.0, MIS_TAKEOFF_ALT=4.0)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_AUTO,
                     modes.SUB_AUTO_TAKEOFF)[0].result == ACCEPTED
    b.run(6.0)
    assert b.vehicle.mode == modes.HOLD and 2.0 < -b.pos_ned_m[2] < 2.3
    assert any("2.0 m above home, beyond GF_MAX_VER_DIST 2 m: HOLD" in t for t in b.texts())


def test_takeoff_and_reset_beyond_the_fence_are_denied():
    b = Bench(GF_MAX_VER_DIST=2.0, GF_MAX_HOR_DIST=100.0)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack, _ = b.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + 3.0)   # AMSL; home at 488 m
    assert ack.result == DENIED and b.vehicle.mode == modes.HOLD
    assert b.command(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + 1.5)[0].result == ACCEPTED
    ack, _ = b.command(RESET_POSE_COMMAND, 500.0, 0.0, -1.0)   # found by the fuzz: resets anywhere, 1e38 m too
    assert ack.result == DENIED and any("Reset denied: x, y 500.0 m from home" in t for t in b.texts())
    assert b.command(RESET_POSE_COMMAND, 1e38, 0.0, -1.0, component=1)[0].result == DENIED
    assert abs(b.pos_ned_m[0]) < 1.0
