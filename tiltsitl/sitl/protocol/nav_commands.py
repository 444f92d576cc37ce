"""Navigation commands outside a mission: go to (DO_REPOSITION), orbit (DO_ORBIT), speed (DO_CHANGE_SPEED)
and heading (CONDITION_YAW), as MAVSDK's Action and QGroundControl's "Go to location" / "Orbit" send them.

Places: latitude and longitude (COMMAND_LONG params 5-6 in degrees, COMMAND_INT x, y in degE7) and
param 7 the altitude above mean sea level, whatever global frame a COMMAND_INT names: PX4 reads them
so, and MAVSDK's do_orbit sends its absolute altitude in a GLOBAL_RELATIVE_ALT frame (the spec would
read that as above home; PX4 is followed). NaN (COMMAND_LONG) or INT32_MAX (COMMAND_INT) keeps that
coordinate of where the vehicle is. A place beyond the geofence is refused (DENIED).

* DO_REPOSITION: param1 speed (m/s, -1 or NaN: MPC_XY_CRUISE), param4 yaw (NaN: keep) in radians,
  as PX4 reads it and MAVSDK's goto_location sends it (the spec says degrees: PX4 is followed); the
  vehicle switches to HOLD and flies there along a jerk-limited leg, then holds (PX4's behaviour).
* DO_ORBIT: param1 radius (m, needed; negative: the other way, as PX4), param2 speed (m/s, positive
  clockwise; NaN: MPC_XY_CRUISE),
  param3 ORBIT_YAW_BEHAVIOUR (NaN: 0, front to the centre), param4 orbits (NaN or 0: for ever); the
  centre in params 5-7. Mode POSCTL.ORBIT (PX4's); after the orbits, HOLD.
* DO_CHANGE_SPEED: param2 m/s (-1: back to MPC_XY_CRUISE) for the legs of the running mode.

Speeds above MPC_XY_VEL_MAX are taken and flown at MPC_XY_VEL_MAX, as PX4 does.
* CONDITION_YAW: param1 deg, param3 direction (-1, 1), param4 1 relative: the heading held.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.geodesy import geodetic_to_ned
from tiltsitl.mavlink.plan_item import HOME_OR_MSL_FRAMES
from tiltsitl.sitl.flight import geofence
from tiltsitl.sitl.flight.setpoints import MAX_DISTANCE_M

C = mavlink
INT32_MAX = 2 ** 31 - 1
MIN_ORBIT_RADIUS_M = 0.5


class NavCommands:
    def __init__(self, autopilot):
        self.ap = autopilot
        self.commands = {
            C.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
            C.MAV_CMD_DO_ORBIT: self._cmd_orbit,
            C.MAV_CMD_DO_CHANGE_SPEED: self._cmd_change_speed,
            C.MAV_CMD_CONDITION_YAW: self._cmd_condition_yaw,
        }

    def _refuse(self, text: str, result: int = C.MAV_RESULT_DENIED):
        self.ap.statustext(C.MAV_SEVERITY_WARNING, text)
        return result, []

    def place(self, p: list, msg) -> tuple[float, float, float] | str:
        """The NED place a command names (see the module), or why it names none."""
        here = [float(v) for v in self.ap.vehicle.pos_ned_m]
        home = self.ap.home
        if msg.get_type() == "COMMAND_INT":
            if msg.frame not in HOME_OR_MSL_FRAMES:
                return f"frame {msg.frame} unsupported (GLOBAL, GLOBAL_RELATIVE_ALT and their _INT forms are)"
            lat = None if msg.x == INT32_MAX else msg.x / 1e7
            lon = None if msg.y == INT32_MAX else msg.y / 1e7
        else:
            lat, lon = (None if math.isnan(p[4]) else p[4]), (None if math.isnan(p[5]) else p[5])
        alt = p[6]
        if not all(v is None or math.isfinite(v) for v in (lat, lon)) or math.isinf(alt):
            return "latitude, longitude and altitude must be finite"
        if lat is not None and abs(lat) > 90.0 or lon is not None and abs(lon) > 180.0:
            return f"latitude {lat} / longitude {lon} out of range"
        n, e, d = geodetic_to_ned(home.lat_deg if lat is None else lat, home.lon_deg if lon is None else lon,
                                  home.alt_m if math.isnan(alt) else alt, home)
        place = (here[0] if lat is None else float(n), here[1] if lon is None else float(e),
                 here[2] if math.isnan(alt) else float(d))
        refusal = geofence.position_refusal(place, self.ap.params) or self.ap.vehicle.auto.zone_refusal(place)
        return refusal if refusal is not None else place

    def _speed(self, value: float) -> float | None | str:
        """A speed parameter: None for the default (NaN, -1 or 0), else its size. Any speed is taken and
        flown within MPC_XY_VEL_MAX (navigator.Guidance.cruise, Orbit.start), as PX4's navigator passes it
        on and FlightTaskAuto / FlightTaskOrbit limit it; only an infinite one is refused."""
        if math.isnan(value) or value in (-1.0, 0.0):
            return None
        if math.isinf(value):
            return f"speed {value:g} m/s"
        return abs(value)

    def _cmd_reposition(self, p: list, msg, ch):
        place = self.place(p, msg)
        if isinstance(place, str):
            return self._refuse(f"Reposition refused: {place}")
        speed = self._speed(p[0])
        if isinstance(speed, str):
            return self._refuse(f"Reposition refused: {speed}")
        yaw = None if math.isnan(p[3]) else math.remainder(p[3], math.tau)   # radians (PX4), see the module
        return self.ap.vehicle.reposition(self.ap.time_s, place, speed, yaw), []

    def _cmd_orbit(self, p: list, msg, ch):
        radius = p[0]
        if not (math.isfinite(radius) and MIN_ORBIT_RADIUS_M <= abs(radius) <= MAX_DISTANCE_M):
            return self._refuse(f"Orbit refused: radius {radius:g} m ({MIN_ORBIT_RADIUS_M:g} m or more)")
        speed = self._speed(p[1])
        if isinstance(speed, str):
            return self._refuse(f"Orbit refused: {speed}")
        # PX4 (FlightTaskOrbit::applyCommandParameters): the radius' sign is the direction and the speed's
        # sign turns it once more: clockwise when both have the same sign
        clockwise = (radius > 0) == (not p[1] < 0)
        radius = abs(radius)
        speed = math.copysign(speed if speed is not None else self.ap.params.get("MPC_XY_CRUISE"),
                              1.0 if clockwise else -1.0)
        behaviour = 0 if math.isnan(p[2]) else p[2]
        if behaviour not in (0, 1, 2, 3, 4):
            return self._refuse(f"Orbit refused: yaw behaviour {behaviour:g} unknown (0-4)")
        orbits = 0.0 if math.isnan(p[3]) else p[3]
        if not 0.0 <= orbits <= 1e3:
            return self._refuse(f"Orbit refused: {orbits:g} orbits")
        center = self.place(p, msg)
        if isinstance(center, str):
            return self._refuse(f"Orbit refused: {center}")
        d = math.hypot(center[0], center[1])
        far = (center[0] + radius * (center[0] / d if d > 0 else 1.0), center[1] + radius * (center[1] / d if d > 0 else 0.0))
        edge = geofence.position_refusal((*far, center[2]), self.ap.params)   # the circle's point farthest from home
        if edge is not None:
            return self._refuse(f"Orbit refused: the circle leaves the fence ({edge})")
        return self.ap.vehicle.start_orbit(self.ap.time_s, center, radius, speed, int(behaviour), orbits), []

    def _cmd_change_speed(self, p: list, msg, ch):
        speed = self._speed(p[1])
        if isinstance(speed, str):
            return self._refuse(f"Change speed refused: {speed}")
        auto = self.ap.vehicle.auto
        auto.cruise_m_s = speed
        for g in (auto.mission.guidance, auto.goto, auto.rtl.guidance if auto.rtl else None):
            if g is not None:
                g.cruise_m_s = speed   # the next leg flies at it
        return C.MAV_RESULT_ACCEPTED, []

    def _cmd_condition_yaw(self, p: list, msg, ch):
        if not math.isfinite(p[0]):
            return self._refuse("Condition yaw refused: param1 (the angle) must be finite")
        v = self.ap.vehicle
        now = v.yaw_rad
        turn = math.radians(p[0]) * (-1.0 if p[2] < 0 else 1.0)
        yaw = math.remainder(now + turn if p[3] == 1.0 else math.radians(p[0]), math.tau)
        return v.set_heading(self.ap.time_s, yaw), []
