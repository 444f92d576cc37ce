"""One flight-plan item as the MAVLink mission protocol carries it, its frames and their scaling, and its place.

The one model of a plan item for both ends of the link: the vehicle stores and checks what a client uploads
(``sitl/flight/plan.py``, ``sitl/protocol/mission_transfer.py``) and the ground station reads and writes
plan files and uploads them (``gcs/plan.py``, ``gcs/plan_flight.py``).

A ``PlanItem`` keeps the fields of MISSION_ITEM_INT exactly as they arrived (so a download returns what was
uploaded, bit for bit); a legacy MISSION_ITEM (float x, y) is held in the same integer form (``from_float``).

Frames (MAV_FRAME, the MAVLink common dialect): x and y of MISSION_ITEM_INT are "local: metres x 1e4, global:
degrees x 1e7" (the message's field descriptions).

* global (``GLOBAL_FRAMES``): GLOBAL, GLOBAL_RELATIVE_ALT, GLOBAL_TERRAIN_ALT and their _INT forms (the _INT
  forms differ only in the legacy float message's scaling, the integer fields are the same degE7); the
  altitude is above mean sea level, above home, or above the terrain (``altitude_reference``).
* local (``LOCAL_FRAMES``): every frame in metres, fixed to the earth (LOCAL_NED, LOCAL_ENU, LOCAL_FRD,
  LOCAL_FLU) or moving with the vehicle (LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED, BODY_FRD).
* MISSION: not a coordinate frame, x and y are the command's params 5 and 6 (held as the global frames' are).

``place_ned`` puts an item in local NED about home, with the flat-earth map that GLOBAL_POSITION_INT uses the
other way (base/geodesy.py), for the frames with a place fixed to the earth that this simulator knows
(``PLACE_FRAMES``). Parameters 1-4 may be NaN ("use the default", as QGroundControl sends an unset yaw).

Pure: messages and numbers in, items and places out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.geodesy import Home, geodetic_to_ned

C = mavlink
DEG_E7 = 1e7                 # MISSION_ITEM_INT x, y of a global frame: degrees x 1e7
LOCAL_E4 = 1e4               # MISSION_ITEM_INT x, y of a local frame: metres x 1e4

# The three plans of the mission protocol (MAV_MISSION_TYPE): a flight plan's mission items, fence, rally points
MISSION, FENCE, RALLY = C.MAV_MISSION_TYPE_MISSION, C.MAV_MISSION_TYPE_FENCE, C.MAV_MISSION_TYPE_RALLY
TYPES = (MISSION, FENCE, RALLY)
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}

AMSL, ABOVE_HOME, ABOVE_TERRAIN = "above mean sea level", "above home", "above terrain"
GLOBAL_FRAMES = {C.MAV_FRAME_GLOBAL: AMSL, C.MAV_FRAME_GLOBAL_INT: AMSL,
                 C.MAV_FRAME_GLOBAL_RELATIVE_ALT: ABOVE_HOME, C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT: ABOVE_HOME,
                 C.MAV_FRAME_GLOBAL_TERRAIN_ALT: ABOVE_TERRAIN, C.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT: ABOVE_TERRAIN}
LOCAL_FRAMES = (C.MAV_FRAME_LOCAL_NED, C.MAV_FRAME_LOCAL_ENU, C.MAV_FRAME_LOCAL_FRD, C.MAV_FRAME_LOCAL_FLU,
                C.MAV_FRAME_LOCAL_OFFSET_NED, C.MAV_FRAME_BODY_NED, C.MAV_FRAME_BODY_OFFSET_NED, C.MAV_FRAME_BODY_FRD)
# The global frames whose altitude this simulator can place (no terrain model): frame -> altitude above home?
# Also the frames of a global setpoint and of a COMMAND_INT place (PX4 takes these four).
HOME_OR_MSL_FRAMES = {f: ref == ABOVE_HOME for f, ref in GLOBAL_FRAMES.items() if ref != ABOVE_TERRAIN}
PLACE_FRAMES = (*HOME_OR_MSL_FRAMES, C.MAV_FRAME_LOCAL_NED)   # the frames place_ned puts in local NED


def scale_of(frame: int) -> float:
    """MISSION_ITEM_INT's integer x, y per unit of MISSION_ITEM's float x, y in ``frame``: 1e4 (metres) in a local
    frame, 1e7 (degrees) in a global frame and in MAV_FRAME_MISSION."""
    return LOCAL_E4 if frame in LOCAL_FRAMES else DEG_E7


def command_name(command: int) -> str:
    """MAV_CMD_NAV_WAYPOINT -> "NAV_WAYPOINT" (the number when unknown)."""
    entry = C.enums["MAV_CMD"].get(command)
    return entry.name.removeprefix("MAV_CMD_") if entry is not None and entry.name else f"command {command}"


def frame_name(frame: int) -> str:
    entry = C.enums["MAV_FRAME"].get(frame)
    return entry.name.removeprefix("MAV_FRAME_") if entry is not None and entry.name else f"frame {frame}"


@dataclass(frozen=True)
class PlanItem:
    """One flight-plan item in MISSION_ITEM_INT's terms (x, y integers: degE7, or metres x 1e4 in a local frame)."""

    frame: int
    command: int
    params: tuple[float, float, float, float]
    x: int
    y: int
    z: float
    autocontinue: int = 1

    @classmethod
    def from_int(cls, msg) -> PlanItem:
        """From a MISSION_ITEM_INT."""
        return cls(int(msg.frame), int(msg.command),
                   (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
                   int(msg.x), int(msg.y), float(msg.z), int(msg.autocontinue))

    @classmethod
    def from_float(cls, msg) -> PlanItem:
        """From a legacy MISSION_ITEM (x, y floats: degrees, or metres in a local frame); ValueError when x or y
        is not finite or too large for the integer form."""
        frame = int(msg.frame)
        return cls(frame, int(msg.command), (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
                   *scaled_xy(frame, float(msg.x), float(msg.y)), float(msg.z), int(msg.autocontinue))

    def to_int(self, seq: int, target: tuple[int, int], mission_type: int, current: int = 0):
        return C.MAVLink_mission_item_int_message(target[0], target[1], seq, self.frame, self.command, current,
                                                  self.autocontinue, *self.params, self.x, self.y, self.z,
                                                  mission_type)

    def to_float(self, seq: int, target: tuple[int, int], mission_type: int, current: int = 0):
        x, y = self.coordinates()
        return C.MAVLink_mission_item_message(target[0], target[1], seq, self.frame, self.command, current,
                                              self.autocontinue, *self.params, x, y, self.z, mission_type)

    def coordinates(self) -> tuple[float, float]:
        """x, y as MISSION_ITEM carries them: degrees, or metres in a local frame."""
        scale = scale_of(self.frame)
        return self.x / scale, self.y / scale

    @property
    def here(self) -> bool:
        """A global item at lat = lon = 0: the vehicle's own position (takeoff, land, loiter)."""
        return self.frame in GLOBAL_FRAMES and self.x == 0 and self.y == 0

    def param(self, i: int, default: float) -> float:
        """Parameter i (1-4), ``default`` when NaN."""
        v = self.params[i - 1]
        return default if math.isnan(v) else v


def scaled_xy(frame: int, x: float, y: float) -> tuple[int, int]:
    """MISSION_ITEM's float x, y in ``frame`` -> MISSION_ITEM_INT's integers; ValueError when one is not finite or
    beyond int32."""
    scale = scale_of(frame)
    if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) * scale >= 2 ** 31:
        raise ValueError(f"x {x:g}, y {y:g} cannot be stored")
    return round(x * scale), round(y * scale)


def place_ned(item: PlanItem, home: Home) -> tuple[float, float, float]:
    """The item's place in local NED about ``home`` (m). GLOBAL: z above mean sea level; GLOBAL_RELATIVE_ALT: above
    home; LOCAL_NED: z down. ValueError for another frame (no place fixed to the earth, or above a terrain this
    simulator does not model)."""
    if item.frame == C.MAV_FRAME_LOCAL_NED:
        return item.x / LOCAL_E4, item.y / LOCAL_E4, float(item.z)
    relative = HOME_OR_MSL_FRAMES.get(item.frame)
    if relative is None:
        raise ValueError(f"frame {frame_name(item.frame)} has no place in local NED here")
    alt_amsl = home.alt_m + item.z if relative else item.z
    n, e, d = geodetic_to_ned(item.x / DEG_E7, item.y / DEG_E7, alt_amsl, home)
    return float(n), float(e), float(d)
