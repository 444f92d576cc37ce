"""Mission, fence and rally plans: what the vehicle can fly of a flight plan, and how it reads the items.

The items are the wire layer's ``PlanItem`` (tiltsitl/mavlink/plan_item.py: the fields as they arrived, the
frames and their scaling, ``place_ned``). ``item_refusal`` and ``plan_refusal`` say, as a MAV_MISSION_RESULT and
a text naming the item and the command, why a plan cannot be taken: the vehicle refuses at upload what it cannot
fly, it never skips an item in flight.

Frames taken (``POSITION_FRAMES``): GLOBAL and GLOBAL_RELATIVE_ALT (and their _INT forms), LOCAL_NED (x, y in
MISSION_ITEM_INT are metres x 1e4, as PX4 reads them), MISSION (no position). Parameters 1-4 may be NaN ("use
the default", as QGroundControl sends an unset yaw); infinities and values out of range are refused. PX4's
numbering: home is not part of the mission, seq 0 is the first item.

Pure: items and parameter values in, results out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.geodesy import Home
from tiltsitl.mavlink import plan_item
from tiltsitl.mavlink.plan_item import (DEG_E7, FENCE, GLOBAL_FRAMES, MISSION, PLACE_FRAMES, RALLY, TYPE_NAMES, PlanItem,
                                        place_ned)
from tiltsitl.sitl.flight import geofence
from tiltsitl.sitl.flight.setpoints import MAX_DISTANCE_M

MISSION_MAX = 500            # items per plan (MISSION_COUNT beyond it: MAV_MISSION_NO_SPACE)
MAX_LOITER_S = 3600.0        # longest hold / loiter time taken (s)

POSITION_FRAMES = PLACE_FRAMES                                      # the frames of an item that names a place
NO_POSITION_FRAMES = (mavlink.MAV_FRAME_MISSION, *POSITION_FRAMES)   # a DO_ item may come in any of them

C = mavlink
ATTITUDE_HOLD = mavlink.MAV_CMD_USER_2   # this vehicle's: hold roll, pitch (deg, params 1-2) along the next legs
# Commands each mission type takes, and whether the item names a place (x, y, z).
NAV_COMMANDS = {C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_NAV_LOITER_TIME,
                C.MAV_CMD_NAV_RETURN_TO_LAUNCH, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_TAKEOFF,
                C.MAV_CMD_NAV_DELAY}   # NAV_DELAY: what MAVSDK's MissionItem.loiter_time_s becomes
# Items the vehicle runs as the command of that name when reached (PX4's MissionBlock::issue_command),
# judged then as the command would be (a disarm in the air is denied and said)
ISSUED = {C.MAV_CMD_COMPONENT_ARM_DISARM, C.MAV_CMD_DO_SET_ACTUATOR}
DO_COMMANDS = {C.MAV_CMD_DO_JUMP, C.MAV_CMD_DO_CHANGE_SPEED, C.MAV_CMD_CONDITION_YAW, C.MAV_CMD_DO_SET_ROI,
               C.MAV_CMD_DO_SET_ROI_LOCATION, C.MAV_CMD_DO_SET_ROI_NONE, ATTITUDE_HOLD, *ISSUED}
# Camera, gimbal, winch and gripper items, as PX4 takes them in a mission (src/modules/mavlink/
# mavlink_mission.cpp, parse_mavlink_mission_item, its MAV_FRAME_MISSION list): stored, sent back on download,
# and passed over in flight, as PX4 passes them on to a payload that this vehicle does not carry. MAVSDK's
# Mission plugin writes them for every MissionItem with a camera_action or a gimbal pitch / yaw.
PAYLOAD_COMMANDS = {C.MAV_CMD_DO_TRIGGER_CONTROL, C.MAV_CMD_DO_DIGICAM_CONTROL, C.MAV_CMD_DO_MOUNT_CONFIGURE,
                    C.MAV_CMD_DO_MOUNT_CONTROL, C.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                    C.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, C.MAV_CMD_SET_CAMERA_FOCUS, C.MAV_CMD_IMAGE_START_CAPTURE,
                    C.MAV_CMD_IMAGE_STOP_CAPTURE, C.MAV_CMD_VIDEO_START_CAPTURE, C.MAV_CMD_VIDEO_STOP_CAPTURE,
                    C.MAV_CMD_DO_CONTROL_VIDEO, C.MAV_CMD_DO_SET_CAM_TRIGG_DIST, C.MAV_CMD_OBLIQUE_SURVEY,
                    C.MAV_CMD_DO_SET_CAM_TRIGG_INTERVAL, C.MAV_CMD_SET_CAMERA_MODE, C.MAV_CMD_SET_CAMERA_SOURCE,
                    C.MAV_CMD_DO_WINCH, C.MAV_CMD_DO_GRIPPER}
POLYGON_COMMANDS = {C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: True, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: False}
CIRCLE_COMMANDS = {C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: True, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: False}
COMMANDS = {
    MISSION: NAV_COMMANDS | DO_COMMANDS | PAYLOAD_COMMANDS,
    FENCE: {*POLYGON_COMMANDS, *CIRCLE_COMMANDS, C.MAV_CMD_NAV_FENCE_RETURN_POINT},
    RALLY: {C.MAV_CMD_NAV_RALLY_POINT},
}
# Items whose x, y, z are a place that must be given (NaN z or lat/lon out of range refused). A
# takeoff, land or loiter at lat = lon = 0 means "where the vehicle is" (an INT item has no NaN).
PLACED = {C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LAND,
          C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_DO_SET_ROI_LOCATION, *COMMANDS[FENCE], C.MAV_CMD_NAV_RALLY_POINT}
HERE_ALLOWED = {C.MAV_CMD_NAV_LOITER_UNLIM, C.MAV_CMD_NAV_LOITER_TIME, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_TAKEOFF}
ARM, DISARM = 1.0, 0.0       # COMPONENT_ARM_DISARM param1

_PARAM_RESULTS = (C.MAV_MISSION_INVALID_PARAM1, C.MAV_MISSION_INVALID_PARAM2, C.MAV_MISSION_INVALID_PARAM3,
                  C.MAV_MISSION_INVALID_PARAM4)


def command_name(command: int) -> str:
    """MAV_CMD_NAV_WAYPOINT -> "NAV_WAYPOINT"; this vehicle's ATTITUDE_HOLD by its meaning."""
    return "USER_2 (attitude hold)" if command == ATTITUDE_HOLD else plan_item.command_name(command)


@dataclass(frozen=True)
class Refusal:
    """Why an item or a plan is refused: MAV_MISSION_RESULT and the text for the pilot."""

    result: int
    text: str


def vertex_count(item: PlanItem) -> int | None:
    """A fence polygon vertex's param1 as PX4 reads it, (uint16_t)(param1 + 0.5f) (mavlink_mission.cpp): the
    nearest whole number, halves up (2.5 -> 3); None when not finite."""
    v = item.params[0]
    return math.floor(v + 0.5) if math.isfinite(v) else None


def roi_location(item: PlanItem) -> bool:
    """A DO_SET_ROI with param1 MAV_ROI_LOCATION: an ROI at the item's place (as DO_SET_ROI_LOCATION)."""
    return item.command == C.MAV_CMD_DO_SET_ROI and item.params[0] == C.MAV_ROI_LOCATION


def jump_target(item: PlanItem) -> int:
    """DO_JUMP's param1 as PX4 stores it (do_jump_mission_index = param1, a C conversion: towards zero);
    -1 when NaN (no item)."""
    return math.trunc(item.param(1, -1.0))


def jump_repeats(item: PlanItem) -> int:
    """DO_JUMP's param2 as PX4 stores it (do_jump_repeat_count = param2: towards zero); -1 repeats for ever."""
    return math.trunc(item.param(2, 0.0))


def command_params(item: PlanItem) -> list[float]:
    """The seven parameters of an item without a place (MAV_FRAME_MISSION): params 1-4, x, y, z, as PX4
    copies them (mission_item params[0..6], x and y of MISSION_ITEM_INT as the integers they are)."""
    return [*item.params, float(item.x), float(item.y), float(item.z)]


def item_refusal(seq: int, item: PlanItem, mission_type: int, params, home: Home) -> Refusal | None:
    """Why item ``seq`` cannot be part of a plan of ``mission_type`` on this vehicle, or None.
    ``params``: ``get(name)`` (the geofence and speed limits)."""
    what = f"{TYPE_NAMES.get(mission_type, 'plan')} item {seq}: {command_name(item.command)}"
    if item.command not in COMMANDS.get(mission_type, ()):
        return Refusal(C.MAV_MISSION_UNSUPPORTED, f"{what} ({item.command}) unsupported")
    placed = item.command in PLACED or roi_location(item)
    frames = POSITION_FRAMES if placed else NO_POSITION_FRAMES
    if item.frame not in frames:
        return Refusal(C.MAV_MISSION_UNSUPPORTED_FRAME, f"{what}: frame {plan_item.frame_name(item.frame)} unsupported")
    for i, v in enumerate(item.params):
        if math.isinf(v):
            return Refusal(_PARAM_RESULTS[i], f"{what}: param{i + 1} is {v}")
    bad = _param_refusal(item, params)
    if bad is not None:
        return Refusal(bad[0], f"{what}: {bad[1]}")
    if not placed or (item.command in HERE_ALLOWED and item.here):
        return None
    return _place_refusal(what, item, params, home, far_ok=mission_type == FENCE)


def plan_refusal(items: list[PlanItem], mission_type: int) -> Refusal | None:
    """Whole-plan checks, once every item is in: DO_JUMP targets, fence polygons complete."""
    if mission_type == MISSION:
        for seq, it in enumerate(items):
            if it.command == C.MAV_CMD_DO_JUMP:
                target = jump_target(it)
                if not (0 <= target < len(items)) or target == seq:
                    return Refusal(C.MAV_MISSION_INVALID_PARAM1, f"mission item {seq}: DO_JUMP to {target}, not "
                                                                 f"another item of 0..{len(items) - 1}")
    if mission_type == FENCE:
        return _fence_refusal(items)
    return None


def _fence_refusal(items: list[PlanItem]) -> Refusal | None:
    """PX4's checks of a fence upload (mavlink_mission.cpp, check_fence_item; MavlinkMissionManagerTest.cpp):
    a polygon's vertex count rounded (vertex_count) must be 3 or more and fit in the rest of the upload
    (INVALID_PARAM1), its vertices all say the same count (INVALID_PARAM1); a vertex of the other polygon
    type or a circle before the polygon ends is MAV_MISSION_INVALID."""
    seq = 0
    while seq < len(items):
        it = items[seq]
        if it.command not in POLYGON_COMMANDS:
            seq += 1
            continue
        n = vertex_count(it)
        if n is None or n < 3 or seq + n > len(items):
            return Refusal(C.MAV_MISSION_INVALID_PARAM1, f"fence item {seq}: a polygon of {it.params[0]:g} vertices "
                                                         f"(rounded: {n}) needs 3 or more, within the "
                                                         f"{len(items)} items")
        for k in range(seq + 1, seq + n):
            g = items[k]
            if g.command != it.command:
                return Refusal(C.MAV_MISSION_INVALID, f"fence item {k}: {command_name(g.command)} inside the "
                                                      f"polygon of items {seq}..{seq + n - 1}")
            if vertex_count(g) != n:
                return Refusal(C.MAV_MISSION_INVALID_PARAM1, f"fence item {k}: a vertex count of "
                                                             f"{g.params[0]:g} in a polygon of {n} vertices")
        seq += n
    return None


def _param_refusal(item: PlanItem, params) -> tuple[int, str] | None:
    cmd, p = item.command, item.params
    nonneg = {C.MAV_CMD_NAV_WAYPOINT: (0, 1), C.MAV_CMD_NAV_LOITER_TIME: (0,), C.MAV_CMD_NAV_DELAY: (0,)}
    for i in nonneg.get(cmd, ()):
        if p[i] < 0.0 or p[i] > (MAX_LOITER_S if i == 0 else MAX_DISTANCE_M):
            why = " (a time of day is not supported)" if cmd == C.MAV_CMD_NAV_DELAY else ""
            return _PARAM_RESULTS[i], f"param{i + 1} {p[i]:g} out of range{why}"
    # A fence circle of any radius is stored, as PX4 stores it (a radius of 0 contains no place: plan_fence),
    # and a DO_CHANGE_SPEED of any speed: the legs fly within MPC_XY_VEL_MAX (navigator.Guidance.cruise).
    if cmd == C.MAV_CMD_DO_JUMP and jump_repeats(item) < -1:
        return C.MAV_MISSION_INVALID_PARAM2, f"repeat count {p[1]:g} (-1 for ever, or 0 and more)"
    if cmd == C.MAV_CMD_COMPONENT_ARM_DISARM and p[0] not in (ARM, DISARM):
        return C.MAV_MISSION_INVALID_PARAM1, f"param1 {p[0]:g}: 1 arms, 0 disarms"
    if cmd == C.MAV_CMD_DO_SET_ROI:
        # PX4 (mavlink_mission.cpp): MAV_ROI_LOCATION (with a place) and MAV_ROI_NONE, else INVALID_PARAM1;
        # MAV_ROI_WPNEXT and WPINDEX PX4 takes, and this vehicle does not model
        mode = p[0]
        if mode in (C.MAV_ROI_WPNEXT, C.MAV_ROI_WPINDEX):
            return C.MAV_MISSION_UNSUPPORTED, f"ROI mode {mode:g} (next waypoint, an item) unsupported"
        wanted = C.MAV_ROI_LOCATION if item.frame in POSITION_FRAMES else C.MAV_ROI_NONE
        if mode not in (wanted, C.MAV_ROI_NONE):
            return C.MAV_MISSION_INVALID_PARAM1, f"ROI mode {mode:g} (3 a location, 0 none)"
    if cmd == C.MAV_CMD_CONDITION_YAW:
        if math.isnan(p[0]):
            return C.MAV_MISSION_INVALID_PARAM1, "yaw angle is NaN"
        if not (math.isnan(p[2]) or p[2] in (-1.0, 0.0, 1.0)) or not (math.isnan(p[3]) or p[3] in (0.0, 1.0)):
            return C.MAV_MISSION_INVALID_PARAM3, "direction must be -1, 0, 1 and relative 0 or 1"
    if cmd == ATTITUDE_HOLD:
        for i in (0, 1):
            if not (math.isnan(p[i]) or abs(p[i]) <= params.get("MIS_TILT_MAX")):
                return _PARAM_RESULTS[i], f"angle {p[i]:g} deg beyond MIS_TILT_MAX {params.get('MIS_TILT_MAX'):g} deg"
    return None


def _place_refusal(what: str, item: PlanItem, params, home: Home, far_ok: bool = False) -> Refusal | None:
    """``far_ok``: a fence zone may lie anywhere on earth, as PX4 stores it (mavlink_mission.cpp checks no
    distance; MAVSDK's geofence example puts a circle at 0 deg, 0 deg): only the flight's places are held
    within MAX_DISTANCE_M of home, where the flat-earth local frame is exact enough to fly."""
    if not math.isfinite(item.z):
        return Refusal(C.MAV_MISSION_INVALID_PARAM7, f"{what}: z is {item.z}")
    if item.frame in GLOBAL_FRAMES:
        if abs(item.x) > 90 * DEG_E7:
            return Refusal(C.MAV_MISSION_INVALID_PARAM5_X, f"{what}: latitude {item.x / DEG_E7:g} deg")
        if abs(item.y) > 180 * DEG_E7:
            return Refusal(C.MAV_MISSION_INVALID_PARAM6_Y, f"{what}: longitude {item.y / DEG_E7:g} deg")
    ned = place_ned(item, home)
    for name, v, result in zip("xyz", ned, (C.MAV_MISSION_INVALID_PARAM5_X, C.MAV_MISSION_INVALID_PARAM6_Y,
                                            C.MAV_MISSION_INVALID_PARAM7)):
        if abs(v) > MAX_DISTANCE_M and not far_ok:
            return Refusal(result, f"{what}: {name} {v:.0f} m from home, beyond {MAX_DISTANCE_M:g} m")
    if item.command in COMMANDS[MISSION] - {C.MAV_CMD_DO_SET_ROI_LOCATION, C.MAV_CMD_DO_SET_ROI}:
        found = geofence.Fence.from_params(params).breach(ned)
        if found is not None:
            result = C.MAV_MISSION_INVALID_PARAM7 if found[0] == "z" else C.MAV_MISSION_INVALID_PARAM5_X
            return Refusal(result, f"{what}: {found[1]}")
    return None

