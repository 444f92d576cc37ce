"""Seeded, bounded hostile MAVLink traffic for the SITL, and the ground station that holds the vehicle
hovering while it arrives. Shared by the test suite (``tests/sitl/protocol/test_bad_input.py``,
``tests/sitl/test_fuzz.py``) and the fuzz driver (``python -m bench.fuzz``, ``make fuzz``).

Two generators, both deterministic for a seed:

* ``malformed_mix(rng, n)``: datagrams that are bad at the framing level (random bytes, truncated
  packets, bad CRCs, valid-CRC packets with wrong payload lengths, unknown message ids, bad flags),
  valid MAVLink 1 and 2 packets mixed, floods (datagrams packed with packets), and valid packets that
  the vehicle must refuse (NaN / infinite / absurd / beyond-the-fence setpoints, non-unit quaternions,
  setpoints and commands for another system, a takeoff to an infinite altitude). Each ``Datagram``
  says how many bad packets SYS_STATUS errors_comm should count for it (0 or 1) and whether it is a
  refused setpoint. Nothing in it may move a hovering vehicle.
* ``Mutator``: valid packets of every message type the autopilot handles (and of every command it
  knows) with fields set to NaN, infinities and integer extremes, bits flipped, bytes set, payloads cut
  or extended, MAVLink 1 and 2 framing, all re-CRC'd so that they pass framing.

``blast`` sends datagrams from a socket of its own at a paced rate (optionally in step with the server,
so that none is lost on any machine); ``Hover`` is a pymavlink ground
station (``bench.harness.Gcs``) that arms the vehicle and streams a hold in OFFBOARD.
"""

from __future__ import annotations

import math
import random
import re
import socket
import struct
import threading
import time
from collections import Counter
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import common as mavlink

from bench.sitl_client import frames

if TYPE_CHECKING:
    from bench.harness import Gcs  # only for the annotation: bench.harness imports this module
from tiltsitl.mavlink import modes

FUZZ_SYSTEM, FUZZ_COMPONENT = 200, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
CLOCK_POLL_S = 0.002            # a blast paced by a clock of its own looks at it this often, at most
SYNC_MARK_US = 1 << 50           # time_usec of a blast's sync PINGs (the mix's own PINGs stay below 2**40)
VEHICLE = 1
OTHER_SYSTEM = 7                 # a system that is not the vehicle
# the geofence of a vehicle under hostile input (PX4's default has none), and a distance well beyond it, within 10 km
FENCE = {"GF_MAX_HOR_DIST": 100.0, "GF_MAX_VER_DIST": 50.0}
FENCE_ARGS = tuple(arg for name, value in FENCE.items() for arg in ("--param", f"{name}={value:g}"))
FENCE_BEYOND_M = 500.0
FLOOD_PACKETS = 60               # packets in one flood datagram
MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
UNKNOWN_IDS = (0xABCDE, 0x7FFF, 9999, 60000)   # not in the common dialect
FLOAT_SPECIALS = (math.nan, math.inf, -math.inf, 3.4e38, -3.4e38, 1e-45, -0.0, 1e30, 1e4, -1e4)
POSITION_NED, ATTITUDE_ONLY, RATES_ONLY = 2552, 7, 128
NAN, INF = math.nan, math.inf


# --- framing ---------------------------------------------------------------------------------------

def frame(msg_id: int, payload: bytes, crc_extra: int, *, v1: bool = False, seq: int = 0,
          src: tuple[int, int] = (FUZZ_SYSTEM, FUZZ_COMPONENT), incompat: int = 0, length: int | None = None) -> bytes:
    """One MAVLink packet around ``payload`` with a correct CRC (``length``: the length field, default
    the payload's)."""
    n = len(payload) if length is None else length
    if v1:
        header = struct.pack("<BBBBB", n, seq & 0xFF, *src, msg_id & 0xFF)
        magic = MAGIC_V1
    else:
        header = struct.pack("<BBBBBB", n, incompat, 0, seq & 0xFF, *src) + struct.pack("<I", msg_id)[:3]
        magic = MAGIC_V2
    crc = mavlink.x25crc(header + payload)
    crc.accumulate(bytes([crc_extra]))
    return bytes([magic]) + header + payload + struct.pack("<H", crc.crc)


def payload_of(msg) -> bytes:
    """The full (untrimmed) payload of a pymavlink message."""
    p = msg.pack(mavlink.MAVLink(None, FUZZ_SYSTEM, FUZZ_COMPONENT))[10:-2]   # MAVLink 2, trailing zeros cut
    return p + bytes(msg.unpacker.size - len(p))


def packet(msg, *, v1: bool = False, seq: int = 0, src=(FUZZ_SYSTEM, FUZZ_COMPONENT)) -> bytes:
    """A valid packet of ``msg`` (MAVLink 2 trims trailing zeros as senders do)."""
    p = payload_of(msg)
    if not v1:
        p = p.rstrip(b"\0") or p[:1]
    return frame(msg.id, p, msg.crc_extra, v1=v1, seq=seq, src=src)


# --- the malformed mix -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Datagram:
    kind: str
    data: bytes
    bad: int = 0            # bad packets SYS_STATUS errors_comm should count for it
    refused: bool = False   # a setpoint (or command) the vehicle must refuse


def harmless(rng: random.Random) -> object:
    """A valid message that changes nothing on the vehicle."""
    return rng.choice([
        mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                          0, 0, 0, 3),
        mavlink.MAVLink_ping_message(rng.getrandbits(40), rng.getrandbits(16), 0, 0),
        mavlink.MAVLink_system_time_message(rng.getrandbits(50), rng.getrandbits(20)),
        mavlink.MAVLink_param_request_read_message(VEHICLE, 1, b"POS_K_X", -1),
    ])


def refused_setpoints() -> list[tuple[str, object]]:
    """(what, message) pairs the vehicle must refuse, each naming the field at fault."""
    def pos(x=0.0, y=0.0, z=-2.0, vel=(0.0, 0.0, 0.0), mask=POSITION_NED, target=VEHICLE, frame_=1, yaw=0.0,
            yaw_rate=0.0):
        return mavlink.MAVLink_set_position_target_local_ned_message(0, target, 1, frame_, mask, x, y, z, *vel,
                                                                     0, 0, 0, yaw, yaw_rate)

    def att(q, mask=ATTITUDE_ONLY, rates=(0.0, 0.0, 0.0), target=VEHICLE):
        return mavlink.MAVLink_set_attitude_target_message(0, target, 1, mask, list(q), *rates, 0.5)
    return [
        ("x is NaN", pos(x=NAN)),
        ("z is inf", pos(z=INF)),
        ("y is -inf", pos(y=-INF)),
        ("yaw is NaN", pos(yaw=NAN)),
        ("vx is NaN (velocity mode)", pos(x=NAN, y=NAN, z=NAN, vel=(NAN, 0.0, 0.0), mask=2503)),
        ("vx absurd", pos(x=NAN, y=NAN, z=NAN, vel=(500.0, 0.0, 0.0), mask=2503)),
        ("yaw_rate absurd", pos(yaw_rate=1e6, mask=2552 & ~mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)),
        ("x beyond the fence", pos(x=FENCE_BEYOND_M)),
        ("z beyond the fence", pos(z=-FENCE_BEYOND_M)),
        ("offset beyond the fence", pos(x=FENCE_BEYOND_M, frame_=mavlink.MAV_FRAME_LOCAL_OFFSET_NED)),
        ("x beyond 10 km", pos(x=2e4)),
        ("another system", pos(x=5.0, target=OTHER_SYSTEM)),
        ("q zero", att((0.0, 0.0, 0.0, 0.0))),
        ("q not unit", att((2.0, 0.0, 0.0, 0.0))),
        ("q NaN", att((NAN, 0.0, 0.0, 0.0))),
        ("rate NaN", att((0.0, 0.0, 0.0, 0.0), mask=RATES_ONLY, rates=(NAN, 0.0, 0.0))),
        ("rate absurd", att((0.0, 0.0, 0.0, 0.0), mask=RATES_ONLY, rates=(0.0, 1e4, 0.0))),
        ("attitude for another system", att((0.7071, 0.7071, 0.0, 0.0), target=OTHER_SYSTEM)),
    ]


def refused_commands() -> list[tuple[str, object]]:
    """Commands that must change nothing: for another system, or with an unusable value."""
    def cmd(command, *p, target=VEHICLE):
        p = list(p) + [NAN] * (7 - len(p))
        return mavlink.MAVLink_command_long_message(target, 1, command, 0, *p)
    return [
        ("land for another system", cmd(mavlink.MAV_CMD_NAV_LAND, target=OTHER_SYSTEM)),
        ("disarm for another system", cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196, target=OTHER_SYSTEM)),
        ("takeoff to inf", cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, INF)),
        ("takeoff beyond the fence", cmd(mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 488.0 + FENCE_BEYOND_M)),
        ("set mode NaN", cmd(mavlink.MAV_CMD_DO_SET_MODE, NAN, NAN, NAN)),
        ("arm with param1 inf", cmd(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, INF)),
    ]


MIX_WEIGHTS = {
    "random bytes": 14, "truncated": 14, "bad CRC": 14, "bad length": 12, "unknown id": 10, "bad flags": 4,
    "MAVLink 1 and 2": 10, "flood": 2, "refused setpoint": 14, "refused command": 4,
}


def malformed_mix(rng: random.Random, n: int) -> list[Datagram]:
    """``n`` datagrams of the mix (MIX_WEIGHTS), seeded by ``rng``."""
    kinds, weights = zip(*MIX_WEIGHTS.items())
    setpoints, commands = refused_setpoints(), refused_commands()
    out = []
    for seq in range(n):
        kind = rng.choices(kinds, weights)[0]
        good = packet(harmless(rng), v1=rng.random() < 0.3, seq=seq)
        lead = good if rng.random() < 0.3 else b""   # a good packet before the bad one, now and then
        if kind == "random bytes":
            data = bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 300)))
            out.append(Datagram(kind, data, 1))
        elif kind == "truncated":
            out.append(Datagram(kind, lead + good[:rng.randint(1, len(good) - 1)], 1))
        elif kind == "bad CRC":
            b = bytearray(good)
            b[rng.randrange(1, len(b))] ^= 1 << rng.randrange(8)   # any byte but the start marker
            out.append(Datagram(kind, lead + bytes(b), 1))
        elif kind == "bad length":
            msg = harmless(rng)
            p = payload_of(msg)
            if rng.random() < 0.5:      # MAVLink 2, longer than the message
                data = frame(msg.id, p + bytes(rng.randint(1, 20)), msg.crc_extra, seq=seq)
            else:                       # MAVLink 1, shorter than the message
                data = frame(msg.id, p[:rng.randrange(0, len(p))], msg.crc_extra, v1=True, seq=seq)
            out.append(Datagram(kind, lead + data, 1))
        elif kind == "unknown id":
            data = frame(rng.choice(UNKNOWN_IDS), bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 40))),
                         rng.getrandbits(8), seq=seq)
            out.append(Datagram(kind, lead + data, 1))
        elif kind == "bad flags":
            msg = harmless(rng)
            out.append(Datagram(kind, lead + frame(msg.id, payload_of(msg), msg.crc_extra, incompat=0x02 | 0x80), 1))
        elif kind == "MAVLink 1 and 2":
            out.append(Datagram(kind, b"".join(packet(harmless(rng), v1=i % 2 == 0, seq=seq + i) for i in range(4))))
        elif kind == "flood":
            out.append(Datagram(kind, b"".join(packet(harmless(rng), v1=rng.random() < 0.5, seq=seq + i)
                                               for i in range(FLOOD_PACKETS))))
        elif kind == "refused setpoint":
            _, msg = rng.choice(setpoints)
            out.append(Datagram(kind, packet(msg, v1=rng.random() < 0.2, seq=seq), 0, True))
        else:
            _, msg = rng.choice(commands)
            out.append(Datagram(kind, packet(msg, seq=seq), 0, True))
    return out


def dense_flood(rng: random.Random, n: int, size: int = 1400) -> list[bytes]:
    """``n`` datagrams of ``size`` bytes packed with valid harmless packets (MAVLink 1 and 2)."""
    pool = [packet(harmless(rng), v1=rng.random() < 0.3, seq=i) for i in range(200)]
    out = []
    for _ in range(n):
        parts, length = [], 0
        while length < size:
            parts.append(rng.choice(pool))
            length += len(parts[-1])
        out.append(b"".join(parts[:-1]))
    return out


# --- mutations of valid packets of every handled type ----------------------------------------------

def layout(msgtype) -> list[tuple[str, int, str, int]]:
    """(field, byte offset, struct code, count) of a message's payload, in wire order."""
    fmt = msgtype.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    out, offset = [], 0
    for name, (count, code) in zip(msgtype.ordered_fieldnames, re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<"))):
        n = int(count or 1)
        out.append((name, offset, code, n))
        offset += n * struct.calcsize("<" + code)   # "s": n bytes
    return out


def templates(autopilot) -> list:
    """A valid message of every type ``autopilot`` handles (and HEARTBEAT), COMMAND_LONG and COMMAND_INT
    for every command it knows plus one it does not."""
    msgs = [
        mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        mavlink.MAVLink_set_mode_message(VEHICLE, 1, modes.HOLD),
        mavlink.MAVLink_param_request_list_message(VEHICLE, 1),
        mavlink.MAVLink_param_request_read_message(VEHICLE, 1, b"POS_K_X", -1),
        mavlink.MAVLink_param_request_read_message(VEHICLE, 1, b"", 3),
        mavlink.MAVLink_param_set_message(VEHICLE, 1, b"POS_K_X", 2.0, mavlink.MAV_PARAM_TYPE_REAL32),
        mavlink.MAVLink_param_set_message(VEHICLE, 1, b"GF_MAX_HOR_DIST", 100.0, mavlink.MAV_PARAM_TYPE_REAL32),
        mavlink.MAVLink_request_data_stream_message(VEHICLE, 1, mavlink.MAV_DATA_STREAM_ALL, 10, 1),
        mavlink.MAVLink_ping_message(123, 4, 0, 0),
        mavlink.MAVLink_timesync_message(0, 1234567),
        mavlink.MAVLink_file_transfer_protocol_message(0, VEHICLE, 1, [1, 0, 0, 3] + [0] * 247),
        mavlink.MAVLink_mission_request_list_message(VEHICLE, 1, 0),
        mavlink.MAVLink_mission_count_message(VEHICLE, 1, 3, 0),
    ]
    for mask, frame_ in ((2552, 1), (2496, 1), (2503, 1), (2048, 1), (3135, 1), (1479, 8)):
        msgs.append(mavlink.MAVLink_set_position_target_local_ned_message(
            0, VEHICLE, 1, frame_, mask, 1.0, -1.0, -2.0, 0.1, 0.2, -0.1, 0.01, 0.02, 0.03, 0.5, 0.1))
    msgs.append(mavlink.MAVLink_set_attitude_target_message(0, VEHICLE, 1, ATTITUDE_ONLY, [1, 0, 0, 0], 0, 0, 0, .5))
    msgs.append(mavlink.MAVLink_set_attitude_target_message(0, VEHICLE, 1, RATES_ONLY, [0, 0, 0, 0], .1, .2, .3, .5))
    commands = sorted(autopilot._commands) + [mavlink.MAV_CMD_DO_PARACHUTE]  # and one it does not know
    for command in commands:
        p = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        msgs.append(mavlink.MAVLink_command_long_message(VEHICLE, 1, command, 0, *p))
        msgs.append(mavlink.MAVLink_command_int_message(VEHICLE, 1, 0, command, 0, 0, *p[:4], 0, 0, 0.0))
    handled = set(autopilot._handlers)
    missing = handled - {m.get_type() for m in msgs}
    for name in sorted(missing):   # a handler added since: a message of zeros to start from
        cls = mavlink.mavlink_map[getattr(mavlink, f"MAVLINK_MSG_ID_{name}")]
        msgs.append(cls(*[([0] * n if n > 1 and c != "s" else (b"" if c == "s" else 0))
                          for _, _, c, n in sorted(layout(cls), key=lambda f: cls.fieldnames.index(f[0]))]))
    return msgs


INT_LIMITS = {"b": (-128, 127), "B": (0, 255), "h": (-2**15, 2**15 - 1), "H": (0, 2**16 - 1),
              "i": (-2**31, 2**31 - 1), "I": (0, 2**32 - 1), "q": (-2**63, 2**63 - 1), "Q": (0, 2**64 - 1)}
MUTATIONS = ("float special", "int extreme", "bit flips", "bytes set", "payload cut", "payload extended",
             "MAVLink 1", "target changed")


class Mutator:
    """Mutated, re-CRC'd packets of the templates; ``counts`` by template type and by mutation."""

    def __init__(self, rng: random.Random, msgs: list):
        self.rng = rng
        self.msgs = msgs
        self.by_type: Counter = Counter()
        self.by_mutation: Counter = Counter()
        self._seq = 0

    def next(self) -> bytes:
        rng = self.rng
        msg = rng.choice(self.msgs)
        cls = type(msg)
        payload = bytearray(payload_of(msg))
        fields = layout(cls)
        kind = rng.choice(MUTATIONS)
        v1 = False
        for _ in range(rng.choice((1, 1, 1, 2, 3))):   # one to three mutations of one kind
            if kind == "float special":
                floats = [f for f in fields if f[2] in "fd"]
                if floats:
                    _, off, code, n = rng.choice(floats)
                    size = struct.calcsize(code)
                    struct.pack_into("<" + code, payload, off + size * rng.randrange(n), rng.choice(FLOAT_SPECIALS))
                    continue
                kind = "int extreme"
            if kind == "int extreme":
                ints = [f for f in fields if f[2] in INT_LIMITS]
                if ints:
                    _, off, code, n = rng.choice(ints)
                    lo, hi = INT_LIMITS[code]
                    value = rng.choice((lo, hi, 0, 1, -1 if lo < 0 else hi - 1, rng.randint(lo, hi)))
                    struct.pack_into("<" + code, payload, off + struct.calcsize(code) * rng.randrange(n), value)
                    continue
                kind = "bit flips"
            if kind == "bit flips":
                for _ in range(rng.randint(1, 3)):
                    payload[rng.randrange(len(payload))] ^= 1 << rng.randrange(8)
            elif kind == "bytes set":
                for _ in range(rng.randint(1, 4)):
                    payload[rng.randrange(len(payload))] = rng.getrandbits(8)
            elif kind == "payload cut" and len(payload) > 1:
                del payload[rng.randrange(1, len(payload)):]
            elif kind == "payload extended" and len(payload) < 255:
                payload += bytes(rng.getrandbits(8) for _ in range(rng.randint(1, min(8, 255 - len(payload)))))
            elif kind == "MAVLink 1":
                v1 = msg.id < 256   # MAVLink 1 has one byte for the id
            elif kind == "target changed":
                targets = [f for f in fields if f[0] in ("target_system", "target_component")]
                if targets:
                    _, off, _, _ = rng.choice(targets)
                    payload[off] = rng.choice((0, 1, 2, OTHER_SYSTEM, 255))
        self.by_type[msg.get_type()] += 1
        self.by_mutation[kind] += 1
        self._seq += 1
        src = (FUZZ_SYSTEM, FUZZ_COMPONENT) if rng.random() < 0.95 else (VEHICLE, 1)   # now and then "our own"
        return frame(msg.id, bytes(payload), msg.crc_extra, v1=v1, seq=self._seq, src=src)


# --- against the real server ------------------------------------------------------------------------

class Hover:
    """A pymavlink GCS that arms the server's vehicle, holds it in OFFBOARD at ``target`` and records
    what it hears: ``positions`` [(wall s, time_boot_ms, x, y, z)], ``status`` [(wall s, SYS_STATUS)],
    ``heartbeats``, STATUSTEXTs in ``gcs.texts``."""

    STREAM_PERIOD_S = 0.05
    HEARTBEAT_PERIOD_S = 1.0

    def __init__(self, gcs: Gcs, target=(0.0, 0.0, -2.0)):
        self.gcs = gcs
        self.target = target
        self.positions: list[tuple[float, int, float, float, float]] = []
        self.status: list[tuple[float, object]] = []
        self.heartbeats: list = []
        self._last_sp = self._last_hb = 0.0

    def __call__(self):
        now = time.monotonic()
        mav = self.gcs.mav
        if now - self._last_sp >= self.STREAM_PERIOD_S:
            self._last_sp = now
            mav.set_position_target_local_ned_send(0, VEHICLE, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_NED,
                                                   *self.target, 0, 0, 0, 0, 0, 0, 0, 0)
        if now - self._last_hb >= self.HEARTBEAT_PERIOD_S:
            self._last_hb = now
            mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self()
            m = self.gcs.pump(0.01)
            if m is None:
                continue
            self.record(m)

    def record(self, m) -> None:
        t = m.get_type()
        if t == "LOCAL_POSITION_NED":
            self.positions.append((time.monotonic(), m.time_boot_ms, m.x, m.y, m.z))
        elif t == "SYS_STATUS":
            self.status.append((time.monotonic(), m))
        elif t == "HEARTBEAT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1:
            self.heartbeats.append(m)

    def take_off(self, tol_m: float = 0.02, timeout_s: float = 20.0) -> None:
        g = self.gcs
        assert g.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, each=self).result == mavlink.MAV_RESULT_ACCEPTED
        ack = g.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD,
                        0, each=self)
        assert ack.result == mavlink.MAV_RESULT_ACCEPTED, ack
        g.wait("LOCAL_POSITION_NED", lambda m: math.dist((m.x, m.y, m.z), self.target) < tol_m, timeout_s=timeout_s,
               each=self)

    def vehicle_s_between(self, w0: float, w1: float) -> float:
        """Simulation seconds that passed between wall times w0 and w1, by the positions heard then."""
        inside = [p for p in self.positions if w0 <= p[0] <= w1]
        return (inside[-1][1] - inside[0][1]) / 1e3 if inside else 0.0

    def alongside(self, fn, pump_s: float = 0.05) -> tuple[float, float, object]:
        """Run ``fn()`` on a thread of its own (a blast) while holding the hover; (wall start, wall end, what
        ``fn`` returned, None if it raised)."""
        result = []
        worker = threading.Thread(target=lambda: result.append(fn()))
        w0 = time.monotonic()
        worker.start()
        while worker.is_alive():
            self.pump(pump_s)
        return w0, time.monotonic(), result[0] if result else None

    def vehicle_s(self) -> float:
        """The vehicle's clock: the latest LOCAL_POSITION_NED time_boot_ms heard, in seconds (0 before any)."""
        return self.positions[-1][1] / 1e3 if self.positions else 0.0

    def speed_between(self, w0: float, w1: float) -> float:
        """Simulation seconds per wall second over the positions heard between wall times w0 and w1."""
        inside = [p for p in self.positions if w0 <= p[0] <= w1]
        (wa, ta, *_), (wb, tb, *_) = inside[0], inside[-1]
        return (tb - ta) / 1e3 / (wb - wa)

    def worst_error_m(self, w0: float, w1: float) -> float:
        return max(math.dist(p[2:], self.target) for p in self.positions if w0 <= p[0] <= w1)


def blast(datagrams: list[bytes], port: int, rate_hz: float, stop: threading.Event | None = None,
          sync_every: int = 0, sync_timeout_s: float = 30.0, clock=time.monotonic) -> int:
    """Send ``datagrams`` to 127.0.0.1:port at about ``rate_hz`` of ``clock`` (seconds: the wall clock, or
    ``Hover.vehicle_s``: so many per simulated second, however fast the machine runs the vehicle) from a
    socket of its own; returns how many were sent (all unless ``stop`` is set, or a sync is not answered
    within ``sync_timeout_s``).

    ``sync_every`` > 0: after that many datagrams a PING from the same socket, and its answer awaited
    before going on. The server handles one socket's packets in order, so by then it has handled all
    before it: at most ``sync_every`` datagrams wait in the socket's buffer, and none is dropped there
    however slowly a loaded machine runs the server (without it, what the buffer cannot hold is lost,
    as UDP does: the way to measure how much a server absorbs, not to count what it saw)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    pinger = mavlink.MAVLink(None, FUZZ_SYSTEM, FUZZ_COMPONENT)
    sent = 0
    try:
        t0 = clock()
        for i, d in enumerate(datagrams):
            if stop is not None and stop.is_set():
                break
            stalled = time.monotonic() + sync_timeout_s   # a clock that stops (a dead vehicle) ends the blast
            while (ahead := t0 + i / rate_hz - clock()) > 0 and time.monotonic() < stalled:
                time.sleep(min(ahead, CLOCK_POLL_S))
            if ahead > 0:
                break
            sock.sendto(d, ("127.0.0.1", port))
            sent += 1
            if sync_every and sent % sync_every == 0 and not _synced(sock, port, pinger, sent, sync_timeout_s):
                break
    finally:
        sock.close()
    return sent


def _synced(sock: socket.socket, port: int, pinger, n: int, timeout_s: float) -> bool:
    """PING the server from ``sock`` (time_usec marks it: SYNC_MARK_US + n) and wait for its answer."""
    mark = SYNC_MARK_US + n
    sock.sendto(mavlink.MAVLink_ping_message(mark, n, 0, 0).pack(pinger), ("127.0.0.1", port))
    deadline = time.monotonic() + timeout_s
    while (left := deadline - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            data = sock.recv(65536)
        except socket.timeout:
            break
        if any(msgid == mavlink.MAVLINK_MSG_ID_PING and struct.unpack_from("<Q", payload.ljust(8, b"\0"))[0] == mark
               for msgid, payload in frames(data)):
            return True
    return False

