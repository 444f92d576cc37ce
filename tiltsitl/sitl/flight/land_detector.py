"""The land detector, in PX4's manner: ground contact, then maybe landed, then landed, each a condition
held for a time, from what a flight controller knows (vertical and horizontal speed, the thrust it
asks for), not from the simulator's ground flag.

* ground contact: vertical speed below LNDMC_Z_VEL_MAX and the upward force the position loop asks
  for below LNDMC_THR_FRAC of the weight (the ground carries the rest), for LNDMC_TRIG_TIME / 3;
* maybe landed: ground contact and the horizontal speed below LNDMC_XY_VEL_MAX, for LNDMC_TRIG_TIME / 3;
* landed: maybe landed for LNDMC_TRIG_TIME.

A disarmed vehicle (motors off) is landed while the ground holds it, and an armed one stays landed
until it first leaves the ground (PX4's detector starts landed and waits for a takeoff). What it means
for the vehicle: ``auto_disarm`` says when to disarm, the one path for every mode (AUTO.LAND,
AUTO.MISSION, AUTO.RTL, OFFBOARD, POSCTL, HOLD): COM_DISARM_LAND s after ``landed`` became true, once
it has flown since arming (0 or less: never, as PX4); COM_DISARM_PRFLT s after arming when it never
left the ground (negative: never).

Pure: the OUT row and the time in, states out.
"""

from __future__ import annotations

import math

from tiltsitl.base.layout import OUT
from tiltsitl.base.params import Derived

_O = OUT   # column indices by name
_VN, _VE, _VD = _O.vel_ned_m_s, _O.vel_ned_m_s + 1, _O.vel_ned_m_s + 2
_FD = _O.cmd_force_ned_n + 2
STAGE_SHARE = 1.0 / 3.0   # ground contact and maybe landed each take this share of LNDMC_TRIG_TIME


class LandDetector:
    def __init__(self, params):
        self._params = params
        self._limits = Derived(params, ("LNDMC_TRIG_TIME", "LNDMC_Z_VEL_MAX", "LNDMC_THR_FRAC", "LNDMC_XY_VEL_MAX"))
        self._delays = Derived(params, ("COM_DISARM_LAND", "COM_DISARM_PRFLT"))
        self.ground_contact = False
        self.maybe_landed = False
        self.landed = True            # it starts on the ground
        self._since: dict[str, float | None] = {"contact": None, "maybe": None, "landed": None}
        self.flew = False             # left the ground since arming
        self._armed_s: float | None = None
        self._landed_s: float | None = None

    def update(self, time_s: float, out, weight_n: float, armed: bool) -> None:
        on_ground = out[_O.on_ground] != 0.0
        if not armed:
            self.ground_contact = self.maybe_landed = self.landed = on_ground
            self._since = dict.fromkeys(self._since)
            self._armed_s, self.flew = None, False
            self._landed_s = time_s if on_ground else None
            return
        if self._armed_s is None:
            self._armed_s = time_s
        if not on_ground:
            self.flew = True
        trig, z_vel_max, thr_frac, xy_vel_max = self._limits.values()
        vn, ve, vd, fd = float(out[_VN]), float(out[_VE]), float(out[_VD]), float(out[_FD])   # Python floats: cheaper
        contact = abs(vd) < z_vel_max and -fd < thr_frac * weight_n
        self.ground_contact = self._held("contact", contact, time_s, trig * STAGE_SHARE)
        slow = math.hypot(vn, ve) < xy_vel_max
        self.maybe_landed = self._held("maybe", self.ground_contact and slow, time_s, trig * STAGE_SHARE)
        was = self.landed
        self.landed = self._held("landed", self.maybe_landed, time_s, trig) or not self.flew
        if self.landed and not was:
            self._landed_s = time_s
        elif not self.landed:
            self._landed_s = None

    def auto_disarm(self, time_s: float, what: str = "Landed") -> str | None:
        """The reason to disarm now (the parameter's name and value; ``what`` names the landing: the
        mode's own words when a mode landed it), or None."""
        delay, preflight = self._delays.values()
        if self.flew and self.landed and self._landed_s is not None and delay > 0.0 \
                and time_s - self._landed_s >= delay:
            return f"{what}, disarmed after {delay:g} s (COM_DISARM_LAND)"
        if not self.flew and self._armed_s is not None and preflight >= 0.0 and time_s - self._armed_s >= preflight:
            return f"Disarmed: no takeoff within {preflight:g} s of arming (COM_DISARM_PRFLT)"
        return None

    def _held(self, name: str, condition: bool, time_s: float, hold_s: float) -> bool:
        """``condition`` has been true for ``hold_s`` up to ``time_s``."""
        if not condition:
            self._since[name] = None
            return False
        if self._since[name] is None:
            self._since[name] = time_s
        return time_s - self._since[name] >= hold_s
