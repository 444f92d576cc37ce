"""``tilt-gcs plan upload|download|clear``: flight plans of QGroundControl (``.plan``) and MAVProxy / QGC WPL
110 (``.waypoints``, ``.txt``) files to and from the vehicle over the MAVLink mission protocol.

Files (pure functions, ``read_plan`` / ``write_plan``):

* ``.plan`` (QGroundControl's JSON): the mission's SimpleItems (a ComplexItem such as a survey is refused
  by name: QGroundControl expands those itself), DO_JUMP targets given as doJumpId and sent as the
  item's seq (as QGroundControl does), null parameters as NaN; ``geoFence`` polygons and circles
  (inclusion / exclusion) as the fence plan; ``rallyPoints`` as the rally plan.
* QGC WPL 110: one item per line, ``seq current frame command p1 p2 p3 p4 x y z autocontinue``, uploaded
  line for line as MAVProxy's ``wp load`` does (so an ArduPilot file's home line 0 becomes a waypoint
  at home: PX4 keeps home out of the mission). Mission items only.

Errors: ``PlanError`` (a bad file: what and where), ``MissionRefused`` (the vehicle's MAV_MISSION_RESULT
and its STATUSTEXT). The transfer client retries as the spec says: a step (a request and its answer) is
sent again after ITEM_TIMEOUT_S without an answer, MAX_RETRIES times; or, with a total deadline
(``Transfer(link, deadline_s=...)``, ``--deadline``), as often as the deadline allows, so that a bad link
makes a transfer slower, not a failure (the failure chance then falls geometrically with the deadline).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from gcs.link import Link, LinkError, LinkLost, NoVehicle
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.base.geodesy import Home, geodetic_to_ned, ned_to_geodetic
from tiltsitl.mavlink.plan_item import (AMSL, DEG_E7, FENCE, GLOBAL_FRAMES, MISSION, RALLY, TYPE_NAMES, PlanItem,
                                        scale_of)

C = mavlink
ITEM_TIMEOUT_S = 1.5     # the spec's default per step
MAX_RETRIES = 5
WPL_HEADER = "QGC WPL 110"
QGC_FENCE_FRAME = C.MAV_FRAME_GLOBAL
QGC_RALLY_FRAME = C.MAV_FRAME_GLOBAL_RELATIVE_ALT
DEFAULT_URL = "udpin:127.0.0.1:14550"
RESULT_NAMES = {k: e.name for k, e in mavlink.enums["MAV_MISSION_RESULT"].items()}


class PlanError(ValueError):
    """A plan file that cannot be read; the text names the file and the place."""


class MissionRefused(LinkError):
    def __init__(self, mission_type: int, result: int, reason: str):
        super().__init__(f"the vehicle refused the {TYPE_NAMES.get(mission_type, mission_type)} upload: "
                         f"{RESULT_NAMES.get(result, result)}" + (f" ({reason})" if reason else ""))
        self.result = result


@dataclass
class Plan:
    mission: list
    fence: list
    rally: list
    types: tuple = (MISSION, FENCE, RALLY)   # the plans the file holds (a WPL file: the mission only)
    planned_home: Home | None = None         # a .plan's plannedHomePosition: where it was laid out

    def of_type(self, mission_type: int) -> list:
        return {MISSION: self.mission, FENCE: self.fence, RALLY: self.rally}[mission_type]


def moved_item(item: PlanItem, home_from: Home, home_to: Home) -> PlanItem:
    """``item`` placed about ``home_to`` as it is about ``home_from``: a global place keeps its north and east
    offsets (the flat-earth map GLOBAL_POSITION_INT uses, ``geodesy``) and, above mean sea level, its height above
    home; "here" items (lat = lon = 0: no place) and local frames stay as they are."""
    if item.frame not in GLOBAL_FRAMES or item.here:
        return item
    north, east, _ = geodetic_to_ned(item.x / DEG_E7, item.y / DEG_E7, home_from.alt_m, home_from)
    lat, lon, _ = ned_to_geodetic(np.array([north, east, 0.0]), home_to)
    z = item.z + (home_to.alt_m - home_from.alt_m) if GLOBAL_FRAMES[item.frame] == AMSL else item.z
    return dataclasses.replace(item, x=round(float(lat) * DEG_E7), y=round(float(lon) * DEG_E7), z=z)


def moved(plan: Plan, home_from: Home, home_to: Home) -> Plan:
    """The whole plan (mission, fence, rally points) laid out about ``home_to`` as it is about ``home_from``:
    one plan flown by several vehicles, each relative to its own home (``tilt-gcs fly PLAN --vehicles``)."""
    def move(items: list) -> list:
        return [moved_item(it, home_from, home_to) for it in items]
    return dataclasses.replace(plan, mission=move(plan.mission), fence=move(plan.fence), rally=move(plan.rally),
                               planned_home=home_to)


# --- files --------------------------------------------------------------------------------------------

def _scaled(frame: int, value: float, where: str) -> int:
    if value is None or not math.isfinite(value):
        raise PlanError(f"{where}: coordinate {value} is not a number")
    return round(value * scale_of(frame))


def _number(v, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise PlanError(f"{where}: expected a number or null, got {v!r}")
    return float(v)


def read_plan(path: Path) -> Plan:
    """A .plan (JSON) or a QGC WPL 110 file."""
    try:
        text = path.read_text()
    except OSError as e:
        raise PlanError(f"{path}: {e.strerror or e}") from None
    if text.startswith(WPL_HEADER):
        return Plan(_read_wpl(path, text), [], [], (MISSION,))
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise PlanError(f"{path}: neither a QGroundControl .plan (JSON: {e}) nor a {WPL_HEADER} file") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan":
        raise PlanError(f'{path}: not a QGroundControl plan (no "fileType": "Plan")')
    mission = doc.get("mission", {})
    return Plan(_read_mission(path, mission), _read_fence(path, doc.get("geoFence", {})),
                _read_rally(path, doc.get("rallyPoints", {})), planned_home=_planned_home(path, mission))


def _planned_home(path: Path, mission: dict) -> Home | None:
    """The mission's plannedHomePosition [lat, lon, alt AMSL], None when the file has none."""
    home = mission.get("plannedHomePosition") if isinstance(mission, dict) else None
    if home is None:
        return None
    if not (isinstance(home, list) and len(home) == 3):
        raise PlanError(f"{path}: plannedHomePosition: expected [latitude, longitude, altitude]")
    lat, lon, alt = (_number(v, f"{path}: plannedHomePosition") for v in home)
    if not all(map(math.isfinite, (lat, lon, alt))):
        raise PlanError(f"{path}: plannedHomePosition: {home} is not a place")
    return Home(lat, lon, alt)


def _read_wpl(path: Path, text: str) -> list:
    items = []
    for n, line in enumerate(text.splitlines()[1:], start=2):
        if not line.strip():
            continue
        f = line.split()
        if len(f) != 12:
            raise PlanError(f"{path}:{n}: expected 12 fields (seq current frame command p1-p4 x y z autocontinue), "
                            f"got {len(f)}")
        try:
            frame, command = int(f[2]), int(f[3])
            p = tuple(float(v) for v in f[4:8])
            x, y, z = (float(v) for v in f[8:11])
            auto = int(f[11])
        except ValueError:
            raise PlanError(f"{path}:{n}: a field is not a number: {line.strip()!r}") from None
        items.append(PlanItem(frame, command, p, _scaled(frame, x, f"{path}:{n}"), _scaled(frame, y, f"{path}:{n}"),
                              z, auto))
    return items


def _read_mission(path: Path, mission: dict) -> list:
    raw = mission.get("items", [])
    ids: dict[int, int] = {}
    items = []
    for k, it in enumerate(raw):
        where = f"{path}: mission item {k + 1}"
        if not isinstance(it, dict) or it.get("type") != "SimpleItem":
            kind = it.get("complexItemType", it.get("type")) if isinstance(it, dict) else type(it).__name__
            raise PlanError(f"{where}: {kind!r} items are not supported (only SimpleItem: expand it in "
                            "QGroundControl first)")
        p = it.get("params")
        if not isinstance(p, list) or len(p) != 7:
            raise PlanError(f"{where}: params must be a list of 7")
        frame, command = int(it.get("frame", 0)), int(it["command"])
        v = [_number(x, f"{where}, params") for x in p]
        if "doJumpId" in it:
            ids[int(it["doJumpId"])] = k
        xy = (0, 0) if math.isnan(v[4]) and math.isnan(v[5]) else (_scaled(frame, v[4], where), _scaled(frame, v[5], where))
        items.append(PlanItem(frame, command, tuple(v[:4]), *xy, 0.0 if math.isnan(v[6]) else v[6],
                              int(bool(it.get("autoContinue", True)))))
    for k, it in enumerate(items):   # QGroundControl's DO_JUMP names its target by doJumpId
        if it.command == C.MAV_CMD_DO_JUMP:
            target = int(it.params[0])
            if target not in ids:
                raise PlanError(f"{path}: mission item {k + 1}: DO_JUMP to doJumpId {target}, which no item has")
            items[k] = PlanItem(it.frame, it.command, (float(ids[target]), *it.params[1:]), it.x, it.y, it.z,
                                it.autocontinue)
    return items


def _point(path: Path, value, where: str) -> tuple[float, float]:
    if not (isinstance(value, list) and len(value) >= 2):
        raise PlanError(f"{path}: {where}: expected [latitude, longitude]")
    return _number(value[0], where), _number(value[1], where)


def _read_fence(path: Path, fence: dict) -> list:
    items = []
    for k, poly in enumerate(fence.get("polygons", [])):
        vertices = [_point(path, v, f"fence polygon {k + 1}") for v in poly.get("polygon", [])]
        if len(vertices) < 3:
            raise PlanError(f"{path}: fence polygon {k + 1} has {len(vertices)} vertices, at least 3 are needed")
        cmd = (C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if poly.get("inclusion", True)
               else C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
        items += [PlanItem(QGC_FENCE_FRAME, cmd, (float(len(vertices)), 0.0, 0.0, 0.0),
                           _scaled(QGC_FENCE_FRAME, a, str(path)), _scaled(QGC_FENCE_FRAME, b, str(path)), 0.0)
                  for a, b in vertices]
    for k, circle in enumerate(fence.get("circles", [])):
        c = circle.get("circle", {})
        lat, lon = _point(path, c.get("center"), f"fence circle {k + 1}")
        radius = _number(c.get("radius"), f"{path}: fence circle {k + 1} radius")
        cmd = C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if circle.get("inclusion", True) else C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
        items.append(PlanItem(QGC_FENCE_FRAME, cmd, (radius, 0.0, 0.0, 0.0), _scaled(QGC_FENCE_FRAME, lat, str(path)),
                              _scaled(QGC_FENCE_FRAME, lon, str(path)), 0.0))
    return items


def _read_rally(path: Path, rally: dict) -> list:
    items = []
    for k, p in enumerate(rally.get("points", [])):
        lat, lon = _point(path, p, f"rally point {k + 1}")
        alt = _number(p[2], f"rally point {k + 1}") if len(p) > 2 else 0.0
        items.append(PlanItem(QGC_RALLY_FRAME, C.MAV_CMD_NAV_RALLY_POINT, (0.0, 0.0, 0.0, 0.0),
                              _scaled(QGC_RALLY_FRAME, lat, str(path)), _scaled(QGC_RALLY_FRAME, lon, str(path)), alt))
    return items


def write_plan(path: Path, plan: Plan) -> None:
    """A .plan (JSON) for a path ending in .plan, else QGC WPL 110 (mission items only)."""
    if path.suffix == ".plan":
        path.write_text(json.dumps(_plan_json(plan), indent=2) + "\n")
        return
    lines = [WPL_HEADER]
    for seq, it in enumerate(plan.mission):
        x, y = it.coordinates()
        lines.append("\t".join([str(seq), "0", str(it.frame), str(it.command), *(f"{p:.8g}" for p in it.params),
                                f"{x:.8f}", f"{y:.8f}", f"{it.z:.6f}", str(it.autocontinue)]))
    path.write_text("\n".join(lines) + "\n")


def _none_if_nan(v: float):
    return None if math.isnan(v) else v


def _plan_json(plan: Plan) -> dict:
    items = []
    for seq, it in enumerate(plan.mission):
        x, y = it.coordinates()
        p = list(it.params)
        if it.command == C.MAV_CMD_DO_JUMP:
            p[0] = p[0] + 1   # seq -> doJumpId
        items.append({"type": "SimpleItem", "doJumpId": seq + 1, "autoContinue": bool(it.autocontinue),
                      "command": it.command, "frame": it.frame, "params": [_none_if_nan(v) for v in p] + [x, y, it.z]})
    polygons, circles, k = [], [], 0
    while k < len(plan.fence):
        it = plan.fence[k]
        if it.command in (C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION):
            n = max(int(it.params[0]), 1)
            polygons.append({"inclusion": it.command == C.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, "version": 1,
                             "polygon": [list(v.coordinates()) for v in plan.fence[k:k + n]]})
            k += n
            continue
        if it.command in (C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, C.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION):
            circles.append({"inclusion": it.command == C.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, "version": 1,
                            "circle": {"center": list(it.coordinates()), "radius": it.params[0]}})
        k += 1
    rally = [[*it.coordinates(), it.z] for it in plan.rally]
    return {"fileType": "Plan", "version": 1, "groundStation": "tilt-gcs",
            "mission": {"version": 2, "firmwareType": C.MAV_AUTOPILOT_PX4, "vehicleType": C.MAV_TYPE_QUADROTOR,
                        "items": items, **({} if plan.planned_home is None else {"plannedHomePosition": [
                            plan.planned_home.lat_deg, plan.planned_home.lon_deg, plan.planned_home.alt_m]})},
            "geoFence": {"version": 2, "polygons": polygons, "circles": circles},
            "rallyPoints": {"version": 2, "points": rally}}


# --- the transfer client --------------------------------------------------------------------------------

class Transfer:
    """Upload, download and clear over a ``Link`` whose vehicle has been heard. ``step_timeout_s``: how long
    a step waits for its answer before it is sent again; ``deadline_s``: None, MAX_RETRIES per step (the
    spec's count), or the total time one transfer (upload, download, clear) may take, retrying until then."""

    def __init__(self, link: Link, step_timeout_s: float = ITEM_TIMEOUT_S, deadline_s: float | None = None):
        self.link = link
        self.step_timeout_s = step_timeout_s
        self.deadline_s = deadline_s
        self._until: float | None = None    # the running transfer's deadline (link clock)

    def _start(self) -> None:
        self._until = None if self.deadline_s is None else self.link.clock() + self.deadline_s

    @property
    def _target(self) -> tuple[int, int]:
        s = self.link.state
        return (s.system_id if s.system_id is not None else 1), s.component_id

    def _addressed(self, msg, mission_type: int, kinds: tuple) -> bool:
        return (msg is not None and msg.get_type() in kinds and getattr(msg, "mission_type", 0) == mission_type
                and (getattr(msg, "target_system", 0), getattr(msg, "target_component", 0)) in (self.link.own_ids, (0, 0)))

    def _exchange(self, send, mission_type: int, kinds: tuple, what: str):
        """Send (``send()``), wait ``step_timeout_s`` for a reply of ``kinds``; again, MAX_RETRIES times or
        until the transfer's deadline."""
        tries = 0
        while True:
            send()
            tries += 1
            try:
                return self.link.wait_for(lambda m: self._addressed(m, mission_type, kinds), self.step_timeout_s,
                                          what)
            except LinkLost:
                raise
            except LinkError:
                self.link.check_alive()
            if self._until is None and tries > MAX_RETRIES:
                raise LinkError(f"no answer: {what}, after {tries} tries of {self.step_timeout_s:g} s")
            if self._until is not None and self.link.clock() >= self._until:
                raise LinkError(f"no answer: {what}, within the {self.deadline_s:g} s deadline ({tries} tries of "
                                f"{self.step_timeout_s:g} s)")

    def upload(self, items: list, mission_type: int) -> None:
        self._start()
        link, target = self.link, self._target
        texts_before = link.state.statustext_count
        kinds = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK")
        last = C.MAVLink_mission_count_message(*target, len(items), mission_type)
        while True:
            msg = self._exchange(lambda: link.send(last), mission_type, kinds,
                                 f"the vehicle's answer in the {TYPE_NAMES[mission_type]} upload")
            if msg.get_type() == "MISSION_ACK":
                if msg.type != C.MAV_MISSION_ACCEPTED:
                    raise MissionRefused(mission_type, msg.type, "; ".join(link.state.texts_since(texts_before)))
                return
            if not 0 <= msg.seq < len(items):
                raise LinkError(f"the vehicle asked for item {msg.seq} of {len(items)}")
            last = items[msg.seq].to_int(msg.seq, target, mission_type)

    def download(self, mission_type: int) -> list:
        self._start()
        link, target = self.link, self._target
        count = self._exchange(lambda: link.send(C.MAVLink_mission_request_list_message(*target, mission_type)),
                               mission_type, ("MISSION_COUNT",), f"the {TYPE_NAMES[mission_type]} count")
        items = []
        for seq in range(count.count):
            while True:
                msg = self._exchange(
                    lambda: link.send(C.MAVLink_mission_request_int_message(*target, seq, mission_type)),
                    mission_type, ("MISSION_ITEM_INT", "MISSION_ACK"), f"{TYPE_NAMES[mission_type]} item {seq}")
                if msg.get_type() == "MISSION_ACK":
                    if msg.type == C.MAV_MISSION_ACCEPTED:
                        continue   # a repeat of the last upload's ACK (PX4 and tiltsitl send it again): not ours
                    raise MissionRefused(mission_type, msg.type, f"while downloading item {seq}")
                if msg.seq == seq:
                    break   # an earlier item repeated by a slow link: ask again
            items.append(PlanItem.from_int(msg))
        link.send(C.MAVLink_mission_ack_message(*target, C.MAV_MISSION_ACCEPTED, mission_type))
        return items

    def clear(self, mission_type: int) -> None:
        self._start()
        link, target = self.link, self._target
        ack = self._exchange(lambda: link.send(C.MAVLink_mission_clear_all_message(*target, mission_type)),
                             mission_type, ("MISSION_ACK",), "the clear's acknowledgement")
        if ack.type != C.MAV_MISSION_ACCEPTED:
            raise MissionRefused(mission_type, ack.type, "clear")


# --- the command line ------------------------------------------------------------------------------------

def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "plan", help="upload, download or clear the vehicle's flight plan: mission items, fence and rally points",
        description="Flight plan files: QGroundControl .plan (mission items, geofence, rally points) or QGC WPL 110 "
                    "(.waypoints, MAVProxy's; mission items only, line for line). Exit codes: 0 done, 1 no vehicle "
                    "or the link failed, 2 a bad file or a plan the vehicle refused.")
    p.add_argument("action", choices=("upload", "download", "clear"))
    p.add_argument("file", nargs="?", help="the flight plan file (upload: read; download: written, .plan or WPL 110)")
    p.add_argument("--connect", default=DEFAULT_URL, metavar="URL", help="MAVLink URL (default: %(default)s)")
    p.add_argument("--timeout", type=float, default=10.0, metavar="S", help="heartbeat wait (default: %(default)g)")
    p.add_argument("--deadline", type=float, default=None, metavar="S",
                   help="retry each step as long as one transfer may take S seconds in all (a bad link); "
                        f"default: the spec's {MAX_RETRIES} retries of {ITEM_TIMEOUT_S:g} s per step")
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    def fail(code: int, text: str) -> int:
        print(f"tilt-gcs plan: error: {text}", file=sys.stderr)
        return code

    if args.action != "clear" and not args.file:
        return fail(EXIT_USAGE, f"{args.action} needs a FILE")
    try:
        plan = read_plan(Path(args.file)) if args.action == "upload" else None
        link = Link.open(args.connect)
    except (PlanError, LinkError) as e:
        return fail(EXIT_USAGE, str(e))
    try:
        link.wait_vehicle(args.timeout)
        t = Transfer(link, deadline_s=args.deadline)
        start = time.monotonic()
        if args.action == "upload":
            for mission_type in plan.types:   # as QGroundControl, all three of a .plan (an empty one clears)
                items = plan.of_type(mission_type)
                t.upload(items, mission_type)
                print(f"{TYPE_NAMES[mission_type]}: {len(items)} items uploaded")
        elif args.action == "download":
            got = Plan(t.download(MISSION), t.download(FENCE), t.download(RALLY))
            write_plan(Path(args.file), got)
            print(f"mission {len(got.mission)}, fence {len(got.fence)}, rally {len(got.rally)} items -> {args.file}")
        else:
            t.clear(C.MAV_MISSION_TYPE_ALL)
            print("mission, fence and rally points cleared")
        print(f"({time.monotonic() - start:.1f} s)")
    except MissionRefused as e:
        return fail(EXIT_USAGE, str(e))
    except (NoVehicle, LinkError, OSError) as e:
        return fail(EXIT_FAILURE, str(e))
    finally:
        link.close()
    return EXIT_OK
