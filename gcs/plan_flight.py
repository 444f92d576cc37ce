"""``tilt-gcs fly FILE.plan`` (or a QGC WPL 110 file): fly a flight plan as QGroundControl does on PX4.

Upload the plan (mission, fence, rally points), AUTO.MISSION, arm (QGroundControl's PX4 flow: mode
first, then arm), record every packet to ``OUT/flight.tlog`` until the vehicle reports the mission
COMPLETE (MISSION_CURRENT.mission_state) and is disarmed or holds (Ctrl-C: it lands and disarms), then
``OUT/plan_report.json`` and a table: per item its place (local NED about HOME_POSITION), when it was
reached (MISSION_ITEM_REACHED, vehicle time) and how close the flown path came to it; the path's length
and duration.

The report reads the flight from the link as it happened (the vehicle's LOCAL_POSITION_NED and
MISSION_ITEM_REACHED), the .tlog is the record for ``tilt-gcs report`` and other tools.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from pymavlink.dialects.v20 import common as mavlink

from gcs.link import CommandFailed, Link, LinkError, NoVehicle
from gcs.plan import MissionRefused, Plan, PlanError, Transfer, read_plan
from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from tiltsitl.base.geodesy import Home
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.signing import Signing, SigningError
from tiltsitl.mavlink.plan_item import MISSION, PLACE_FRAMES, TYPE_NAMES, PlanItem, command_name, place_ned
from tiltsitl.telemetry.tlog import TlogWriter

C = mavlink
FLIGHT_TIMEOUT_S = 900.0   # wall seconds a plan may take to fly
PLACED = (C.MAV_CMD_NAV_WAYPOINT, C.MAV_CMD_NAV_TAKEOFF, C.MAV_CMD_NAV_LAND, C.MAV_CMD_NAV_LOITER_TIME,
          C.MAV_CMD_NAV_LOITER_UNLIM)


@dataclass
class ItemReport:
    seq: int
    command: str
    place_ned_m: list | None
    reached_s: float | None
    closest_m: float | None


def item_place(item: PlanItem, home: Home) -> tuple[float, float, float] | None:
    """The NED place of a flight plan item (None for items without one, "here" at lat = lon = 0, or a frame
    ``place_ned`` cannot place: the vehicle refuses those)."""
    if item.command not in PLACED or item.here or item.frame not in PLACE_FRAMES:
        return None
    return place_ned(item, home)


def report(items: list, home: Home, path: list, reached: dict) -> dict:
    """``path``: (t_s, n, e, d) samples; ``reached``: seq -> vehicle time (s)."""
    rows = []
    for seq, it in enumerate(items):
        place = item_place(it, home)
        closest = None if place is None or not path else min(math.dist(place, p[1:]) for p in path)
        rows.append(ItemReport(seq, command_name(it.command),
                               None if place is None else [round(v, 3) for v in place], reached.get(seq),
                               None if closest is None else round(closest, 3)))
    length = sum(math.dist(a[1:], b[1:]) for a, b in zip(path, path[1:]))
    return {"items": [asdict(r) for r in rows], "items_reached": len(reached), "items_total": len(items),
            "path_length_m": round(length, 3), "duration_s": round(path[-1][0] - path[0][0], 3) if path else 0.0}


def table(rep: dict) -> str:
    lines = [f"{'seq':>3}  {'command':<22} {'reached (s)':>11}  {'closest (m)':>11}"]
    for r in rep["items"]:
        t = "-" if r["reached_s"] is None else f"{r['reached_s']:.2f}"
        d = "-" if r["closest_m"] is None else f"{r['closest_m']:.3f}"
        lines.append(f"{r['seq']:>3}  {r['command']:<22} {t:>11}  {d:>11}")
    lines.append(f"{rep['items_reached']} of {rep['items_total']} items reached; path {rep['path_length_m']:.1f} m "
                 f"in {rep['duration_s']:.1f} s")
    return "\n".join(lines)


def home_from(msg) -> Home:
    """HOME_POSITION -> Home."""
    return Home(msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1e3)


def home_of(link: Link, timeout_s: float) -> Home:
    """The vehicle's home, asked for (REQUEST_MESSAGE HOME_POSITION) and waited for."""
    got: list = []

    def note(msg) -> None:
        if msg.get_type() == "HOME_POSITION":
            got[:] = [home_from(msg)]
    link.add_listener(note)
    try:
        link.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_HOME_POSITION)
        link.wait_for(lambda m: bool(got), timeout_s, "HOME_POSITION")
    finally:
        link.remove_listener(note)
    return got[0]


def fly_plan(link: Link, plan: Plan, out: Path, *, heartbeat_timeout_s: float, flight_timeout_s: float,
             progress=sys.stdout) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    state = link.wait_vehicle(heartbeat_timeout_s)
    transfer = Transfer(link)
    for mission_type in plan.types:
        transfer.upload(plan.of_type(mission_type), mission_type)
        print(f"{TYPE_NAMES[mission_type]}: {len(plan.of_type(mission_type))} items uploaded", file=progress)
    home: list = []
    path: list = []
    reached: dict = {}
    complete = [False]

    def note(msg) -> None:
        kind = msg.get_type()
        if kind == "HOME_POSITION":
            home[:] = [home_from(msg)]
        elif kind == "LOCAL_POSITION_NED":
            path.append((msg.time_boot_ms / 1e3, msg.x, msg.y, msg.z))
        elif kind == "MISSION_ITEM_REACHED":
            reached.setdefault(int(msg.seq), state.time_boot_ms / 1e3 if state.time_boot_ms else None)
        elif kind == "MISSION_CURRENT":
            complete[0] = msg.mission_state == C.MISSION_STATE_COMPLETE
    with TlogWriter(out / "flight.tlog") as log:
        link.log = log
        link.add_listener(note)
        try:
            link.command(C.MAV_CMD_REQUEST_MESSAGE, C.MAVLINK_MSG_ID_HOME_POSITION)
            link.set_mode(modes.MISSION)
            link.arm()
            link.wait_for(lambda m: complete[0], flight_timeout_s, "the mission to complete")
            link.wait_for(lambda m: not state.armed or state.landed_state != C.MAV_LANDED_STATE_LANDING, 60.0,
                          "the vehicle to settle")
        except KeyboardInterrupt:   # Ctrl-C: land, as a mission file's flight does (logged, the log then closed)
            if state.armed:
                link.abort_landing(lambda text: print(text, file=sys.stderr, flush=True))
            raise
        finally:
            link.remove_listener(note)
            link.log = None
    if not home:
        raise LinkError("the vehicle sent no HOME_POSITION: the plan's places cannot be located")
    rep = report(plan.of_type(MISSION), home[0], path, reached)
    (out / "plan_report.json").write_text(json.dumps(rep, indent=2) + "\n")
    return rep


def run_command(args) -> int:
    """``tilt-gcs fly`` with a plan file (its --connect, --out, --timeout)."""
    def fail(code: int, text: str) -> int:
        print(f"\ntilt-gcs fly: error: {text}", file=sys.stderr)
        return code

    try:
        plan = read_plan(Path(args.mission))
        signing = Signing.from_file(args.signing_key, time.time()) if getattr(args, "signing_key", None) else None
        link = Link.open(args.connect, signing=signing)
    except (PlanError, LinkError, SigningError) as e:
        return fail(EXIT_USAGE, str(e))
    try:
        rep = fly_plan(link, plan, Path(args.out), heartbeat_timeout_s=args.timeout, flight_timeout_s=FLIGHT_TIMEOUT_S)
    except (MissionRefused, CommandFailed) as e:
        return fail(EXIT_USAGE, str(e))
    except (NoVehicle, LinkError, OSError) as e:
        return fail(EXIT_FAILURE, f"{e} (the log so far is kept)")
    except KeyboardInterrupt:
        print("\ntilt-gcs fly: interrupted (the log so far is kept)", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        link.close()
    print(table(rep))
    print(f"results in {args.out}/ (flight.tlog, plan_report.json)")
    return EXIT_OK
