"""``tilt-gcs replay FILE.tlog --to URL``: send a recorded flight again, paced by its timestamps, so
that QGroundControl or MAVProxy can watch it (the idea of pymavlink's ``tools/mavplayback.py``).

Only the vehicle's packets are sent (those of the system of the first autopilot HEARTBEAT; a ground
station's own packets in the log, such as ``tilt-gcs fly``'s setpoints, are left out), byte for byte
as recorded, sequence numbers included. Each goes out when ``(record time - first record time -
start) / speed`` wall seconds have passed since the replay (or its loop) began.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.exitcodes import EXIT_FAILURE, EXIT_OK, EXIT_USAGE
from tiltsitl.telemetry import tlog

SLEEP_MAX_S = 0.05       # longest sleep between packets (keeps Ctrl-C responsive)


@dataclass(frozen=True)
class Record:
    time_s: float        # the record's timestamp, seconds since the epoch
    packet: bytes
    system_id: int
    component_id: int


def read_records(path: str | Path) -> tuple[list[Record], int | None]:
    """Every decodable packet of a .tlog with its record timestamp, in file order, and the vehicle's
    system id: that of the first autopilot (non-GCS) HEARTBEAT in the log (None if there is none)."""
    out = []
    vehicle_id = None
    for msg in tlog.read_messages(path):
        if (vehicle_id is None and msg.get_type() == "HEARTBEAT" and msg.autopilot != mavlink.MAV_AUTOPILOT_INVALID
                and msg.type != mavlink.MAV_TYPE_GCS):
            vehicle_id = msg.get_srcSystem()
        out.append(Record(float(msg._timestamp), bytes(msg.get_msgbuf()), msg.get_srcSystem(), msg.get_srcComponent()))
    return out, vehicle_id


def schedule(records: list[Record], system_id: int | None, start_s: float = 0.0,
             speed: float = 1.0) -> list[tuple[float, bytes]]:
    """(wall offset s, packet) of the vehicle's records from ``start_s`` into the log on, at ``speed``."""
    mine = [r for r in records if system_id is None or r.system_id == system_id]
    if not mine:
        return []
    t0 = mine[0].time_s + start_s
    return [((r.time_s - t0) / speed, r.packet) for r in mine if r.time_s >= t0]


def play(plan: list[tuple[float, bytes]], send, clock=time.monotonic, sleep=time.sleep) -> int:
    """Send every packet of ``plan`` at its offset from now; returns how many were sent."""
    begin = clock()
    for offset, packet in plan:
        while (wait := begin + offset - clock()) > 0:
            sleep(min(wait, SLEEP_MAX_S))
        send(packet)
    return len(plan)


def add_parser(subparsers) -> None:
    p = subparsers.add_parser(
        "replay", help="re-send a recorded flight's vehicle messages, paced as recorded",
        description="Send the vehicle's packets of a .tlog to a MAVLink URL (QGroundControl: udpout:127.0.0.1:14550),"
                    " paced by the log's timestamps.")
    p.add_argument("tlog", help="the log (.tlog)")
    p.add_argument("--to", required=True, metavar="URL", help="where to send, e.g. udpout:127.0.0.1:14550")
    p.add_argument("--speed", type=float, default=1.0, metavar="X", help="replay speed (default: 1)")
    p.add_argument("--start", type=float, default=0.0, metavar="S",
                   help="skip the first S seconds of the log (default: 0)")
    p.add_argument("--loop", action="store_true", help="start again at the end, until Ctrl-C")
    p.set_defaults(func=run_command)


def run_command(args) -> int:
    if not args.speed > 0 or not args.start >= 0:
        print("tilt-gcs replay: error: --speed must be positive and --start not negative", file=sys.stderr)
        return EXIT_USAGE
    try:
        records, vehicle_id = read_records(args.tlog)
        plan = schedule(records, vehicle_id, args.start, args.speed)
    except (OSError, ValueError) as e:  # no such file, or not a .tlog
        print(f"tilt-gcs replay: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    if not plan:
        print(f"tilt-gcs replay: error: {args.tlog} holds no vehicle packets after {args.start:g} s", file=sys.stderr)
        return EXIT_USAGE
    try:
        conn = mavutil.mavlink_connection(args.to, input=False)
    except Exception as e:  # noqa: BLE001 - pymavlink raises bare Exceptions for bad URLs
        print(f"tilt-gcs replay: error: cannot open {args.to}: {e}", file=sys.stderr)
        return EXIT_USAGE
    length_s = plan[-1][0]
    print(f"replaying {len(plan)} packets ({length_s:.1f} s at x{args.speed:g}) to {args.to}", file=sys.stderr)
    try:
        while True:
            play(plan, conn.write)
            if not args.loop:
                break
    except OSError as e:
        print(f"tilt-gcs replay: error: {e}", file=sys.stderr)
        return EXIT_FAILURE
    finally:
        conn.close()
    return EXIT_OK
