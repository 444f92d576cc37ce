"""Geofence: a cylinder around home (PX4's GF_MAX_HOR_DIST, GF_MAX_VER_DIST) and what a breach does (GF_ACTION).

Home is the origin of local NED: the horizontal distance is hypot(x, y), the height -z. A limit of 0
switches that side of the fence off, GF_ACTION 0 the whole fence (as in PX4). Two guards:

* ``check_target(target, params)``: an offboard position target beyond the fence is refused
  (``SetpointError`` naming "x, y" or "z"), so no setpoint flies the vehicle out. Velocity and
  acceleration targets name no place; the vehicle's own breach catches where they lead.
  ``takeoff_refusal`` does the same for a takeoff altitude, ``position_refusal`` for a simulator reset.
* ``Monitor.update(pos_ned_m, params)``: the vehicle itself left the fence -> the GF_ACTION to take and
  the text to say, once per breach (it re-arms when the vehicle is back inside), and again each time
  the vehicle gets RETRIGGER_M farther out (the pilot may fly it back in, not on out). ``act`` applies it:
  1 warning only, 2 HOLD where it is, 3 Return (AUTO.RTL, as PX4: climb to RTL_RETURN_ALT, home or the
  nearest rally point, land), 4 Terminate (motors off: it falls), 5 LAND. Neither HOLD nor Return
  interrupts a landing (AUTO.LAND, or the descent of an RTL or a mission).

Pure apart from ``act``, which calls the vehicle's commands.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import POS_MODE_POSITION
from tiltsitl.base.params import Derived
from tiltsitl.mavlink import modes
from tiltsitl.sitl.flight.setpoints import MAX_DISTANCE_M, PositionTarget, SetpointError

NONE, WARN, HOLD, RETURN, TERMINATE, LAND = range(6)   # GF_ACTION values (PX4's)
ACTION_NAMES = {NONE: "no action", WARN: "warning only", HOLD: "HOLD", RETURN: "Return (AUTO.RTL)",
                TERMINATE: "TERMINATE (motors off)", LAND: "LAND"}
SEVERITY = mavlink.MAV_SEVERITY_CRITICAL   # of the breach STATUSTEXT
RETRIGGER_M = 2.0                          # outside, the action again each time it gets this much farther out
FENCE_PARAMS = ("GF_ACTION", "GF_MAX_HOR_DIST", "GF_MAX_VER_DIST")   # what a Fence is made of


@dataclass(frozen=True)
class Fence:
    action: int        # GF_ACTION
    max_hor_m: float   # GF_MAX_HOR_DIST, 0: none
    max_ver_m: float   # GF_MAX_VER_DIST, 0: none

    @classmethod
    def from_params(cls, params) -> Fence:
        """From anything with ``get(name) -> float`` (a ParamStore)."""
        return cls.from_values([params.get(name) for name in FENCE_PARAMS])

    @classmethod
    def from_values(cls, values) -> Fence:
        """From the values of FENCE_PARAMS, in that order."""
        action, max_hor_m, max_ver_m = values
        return cls(int(action), float(max_hor_m), float(max_ver_m))

    @property
    def enabled(self) -> bool:
        return self.action != NONE and (self.max_hor_m > 0.0 or self.max_ver_m > 0.0)

    def breach(self, pos_ned_m) -> tuple[str, str] | None:
        """(the fields at fault, what is wrong) when ``pos_ned_m`` is beyond the fence, else None."""
        if not self.enabled:
            return None
        x, y, z = float(pos_ned_m[0]), float(pos_ned_m[1]), float(pos_ned_m[2])
        if self.max_hor_m > 0.0:
            d = math.hypot(x, y)
            if d > self.max_hor_m:
                return "x, y", f"{d:.1f} m from home, beyond GF_MAX_HOR_DIST {self.max_hor_m:g} m"
        if self.max_ver_m > 0.0 and -z > self.max_ver_m:
            return "z", f"{-z:.1f} m above home, beyond GF_MAX_VER_DIST {self.max_ver_m:g} m"
        return None

    def excess_m(self, pos_ned_m) -> float:
        """How far beyond the fence ``pos_ned_m`` is (the farther side; negative inside)."""
        x, y, z = (float(v) for v in pos_ned_m[:3])
        hor = math.hypot(x, y) - self.max_hor_m if self.max_hor_m > 0.0 else -math.inf
        ver = -z - self.max_ver_m if self.max_ver_m > 0.0 else -math.inf
        return max(hor, ver)


def check_target(target: PositionTarget, params) -> None:
    """Raise SetpointError when a position target lies beyond the fence."""
    if target.pos_mode != POS_MODE_POSITION:
        return
    found = Fence.from_params(params).breach(target.pos_ned_m)
    if found is not None:
        fields, why = found
        raise SetpointError(f"{fields} {why}", fields)


def position_refusal(pos_ned_m, params) -> str | None:
    """Why the vehicle may not be put at ``pos_ned_m`` (a simulator reset): beyond the sanity envelope of
    setpoints or beyond the fence; None if it may."""
    for name, v in zip("xyz", pos_ned_m):
        if not abs(v) <= MAX_DISTANCE_M:
            return f"{name} {v:g} m is beyond the sanity limit {MAX_DISTANCE_M:g} m"
    found = Fence.from_params(params).breach(pos_ned_m)
    return None if found is None else f"{found[0]} {found[1]}"


def takeoff_refusal(altitude_m: float, params) -> str | None:
    """Why a takeoff to ``altitude_m`` above home is refused (not finite, beyond the fence), or None."""
    if not math.isfinite(altitude_m):
        return f"Takeoff denied: altitude {altitude_m} m"
    found = Fence.from_params(params).breach((0.0, 0.0, -altitude_m))
    return None if found is None else f"Takeoff denied: {found[1]}"


class Monitor:
    """Watches the vehicle's position: ``update`` returns (GF_ACTION, text) when it leaves the fence."""

    def __init__(self):
        self.outside = False
        self._acted_beyond_m = 0.0   # how far out the vehicle was when the action was last taken
        self._fence: Fence | None = None   # the fence of the parameters last seen (made again when they change)
        self._limits: Derived | None = None   # GF_* of the store ``update`` is given
        self._fence_values: tuple = ()        # those the fence was made of

    def update(self, pos_ned_m, params, flying: bool = True) -> tuple[int, str] | None:
        """``flying``: armed and off the ground (else nothing is done and the state kept)."""
        if not flying:
            return None
        if self._limits is None or self._limits.params is not params:
            self._limits = Derived(params, FENCE_PARAMS)
        values = self._limits.values()
        if self._fence is None or values != self._fence_values:
            self._fence, self._fence_values = Fence.from_values(values), values
        fence = self._fence
        found = fence.breach(pos_ned_m)
        if found is None:
            self.outside = False
            return None
        beyond = fence.excess_m(pos_ned_m)
        if self.outside and beyond < self._acted_beyond_m + RETRIGGER_M:
            return None
        self.outside = True
        self._acted_beyond_m = beyond
        return fence.action, f"Geofence breached: {found[1]}: {ACTION_NAMES[fence.action]}"


def act(action: int, vehicle, time_s: float) -> None:
    """Apply a GF_ACTION to a ``vehicle.Vehicle``."""
    landing = vehicle.mode == modes.LAND or vehicle.auto.landing(vehicle.mode)
    if action == HOLD and vehicle.mode != modes.HOLD and not landing:
        vehicle.set_mode(time_s, modes.HOLD)
    elif action == RETURN and vehicle.mode != modes.RTL and not landing:
        vehicle.return_to_launch(time_s)
    elif action == LAND:
        vehicle.land(time_s)
    elif action == TERMINATE:
        vehicle.disarm(time_s, force=True)
