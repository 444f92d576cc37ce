"""Fuzzing the SITL's MAVLink side with seeded, bounded hostile traffic.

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

``tests/test_sitl_fuzz.py`` blasts a short mix at the real server in ``make test``; ``make fuzz`` runs
this file: the mutation fuzz in process (every packet through the parser and the autopilot, the state
checked after each batch), then both generators against the real ``tiltsitl serve`` while it hovers.
It prints the counts and exits non-zero on a failed check:

    python tests/fuzz_sitl.py [--seconds 90] [--seed 1]
"""

from __future__ import annotations

import argparse
import math
import random
import re
import socket
import struct
import sys
import threading
import time
from collections import Counter
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Bench, Gcs, Server, free_udp_port

from tiltsitl.mavlink import modes

FUZZ_SYSTEM, FUZZ_COMPONENT = 200, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER
VEHICLE = 1
OTHER_SYSTEM = 7                 # a system that is not the vehicle
FENCE_BEYOND_M = 500.0           # well beyond the default geofence (GF_MAX_HOR_DIST 100 m), within 10 km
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


# --- in process: every packet through the parser and the autopilot ---------------------------------

def finite_targets(vehicle) -> str | None:
    """What is not finite in the vehicle's targets, or None."""
    p = vehicle.position_target
    if p is not None:
        values = list(p.vel_ned_m_s) + list(p.acc_ned_m_s2) + [p.yaw_rad, p.yaw_rate_rad_s]
        if p.pos_mode == 0:
            values += list(p.pos_ned_m)
        if not all(math.isfinite(v) for v in values):
            return f"position target {p}"
    a = vehicle.attitude_target
    if a is not None:
        if not all(math.isfinite(v) for v in list(a.quat) + list(a.omega_frd_rad_s)):
            return f"attitude target {a}"
        if abs(math.sqrt(sum(v * v for v in a.quat)) - 1.0) > 1e-6:
            return f"attitude target not unit {a}"
    return None


MAX_STATUSTEXTS_PER_S = 100   # STATUSTEXT packets per simulation second beyond this are a flood


def fuzz_in_process(seed: int, seconds: float) -> dict:
    """Mutations of every handled message type, and the malformed mix, through one Bench vehicle (armed,
    flying in OFFBOARD) for ``seconds`` of wall time: the state and the targets are checked after
    every batch. Returns the counts; ``problems`` lists what failed."""
    rng = random.Random(seed)
    lines: list[str] = []
    b = Bench()
    b.autopilot.console = lines.append
    mutator = Mutator(rng, templates(b.autopilot))
    mix: Counter = Counter()
    mix_pool = malformed_mix(rng, 5000)
    hold = mavlink.MAVLink_set_position_target_local_ned_message(0, VEHICLE, 1, 1, POSITION_NED,
                                                                 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)
    b.send(hold)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD)
    problems: list[str] = []
    sent = texts = 0
    max_dist = 0.0
    t_end = time.monotonic() + seconds
    peer = ("127.0.0.1", 1)
    while time.monotonic() < t_end and len(problems) < 20:
        for k in range(20):
            if k % 4 == 0:
                d = rng.choice(mix_pool)
                data = d.data
                mix[d.kind] += 1
            else:
                data = mutator.next()
            sent += 1
            for msg in b.channel.parse(data, peer):
                b.autopilot.handle(msg, b.channel)
        b.step(2)
        out_msgs = b.channel.take()
        texts += sum(1 for p in out_msgs if p[7] == mavlink.MAVLINK_MSG_ID_STATUSTEXT and p[0] == MAGIC_V2)
        if not np.isfinite(b.fleet.x).all():
            problems.append(f"state not finite at t = {b.fleet.t:.3f} s")
            break
        bad = finite_targets(b.vehicle)
        if bad:
            problems.append(bad)
        max_dist = max(max_dist, float(np.hypot(*b.pos_ned_m[:2])))
        if rng.random() < 0.002:   # back into the air now and then (mutations land, disarm, reset ...)
            b.autopilot.handle(b.channel.parse(packet(hold), peer)[0], b.channel)
            for command, p in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
                               (mavlink.MAV_CMD_DO_SET_MODE, (1, modes.MAIN_OFFBOARD))):
                b.autopilot.handle(b.channel.parse(packet(mavlink.MAVLink_command_long_message(
                    VEHICLE, 1, command, 0, *(list(p) + [0.0] * (7 - len(p))))), peer)[0], b.channel)
    if texts > MAX_STATUSTEXTS_PER_S * b.fleet.t:
        problems.append(f"STATUSTEXT flood: {texts} in {b.fleet.t:.1f} s")
    if b.autopilot.handler_errors:
        problems.append(f"{b.autopilot.handler_errors} handler errors: " + " | ".join(
            line for line in lines if line.startswith("error handling"))[:2000])
    result = {"datagrams": sent, "sim_s": round(float(b.fleet.t), 3), "statustexts": texts,
              "mutated_by_type": dict(b_sorted(mutator.by_type)), "by_mutation": dict(b_sorted(mutator.by_mutation)),
              "mix_by_kind": dict(b_sorted(mix)), "good": b.channel.good_packets,
              "bad": b.channel.decode_errors, "bad_by_kind": b.channel.errors_by_kind,
              "rejected_setpoints": b.autopilot.rejected_setpoints, "handler_errors": b.autopilot.handler_errors,
              "texts_held": b.autopilot.texts_held, "max_horizontal_m": round(max_dist, 1), "problems": problems}
    return result


def b_sorted(counter: Counter) -> list:
    return sorted(counter.items(), key=lambda kv: -kv[1])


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

    def speed_between(self, w0: float, w1: float) -> float:
        """Simulation seconds per wall second over the positions heard between wall times w0 and w1."""
        inside = [p for p in self.positions if w0 <= p[0] <= w1]
        (wa, ta, *_), (wb, tb, *_) = inside[0], inside[-1]
        return (tb - ta) / 1e3 / (wb - wa)

    def worst_error_m(self, w0: float, w1: float) -> float:
        return max(math.dist(p[2:], self.target) for p in self.positions if w0 <= p[0] <= w1)


def blast(datagrams: list[bytes], port: int, rate_hz: float, stop: threading.Event | None = None) -> int:
    """Send ``datagrams`` to 127.0.0.1:port at about ``rate_hz`` from a socket of its own; returns how many
    were sent (all unless ``stop`` is set)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent = 0
    try:
        t0 = time.monotonic()
        for i, d in enumerate(datagrams):
            if stop is not None and stop.is_set():
                break
            due = t0 + i / rate_hz
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            sock.sendto(d, ("127.0.0.1", port))
            sent += 1
    finally:
        sock.close()
    return sent


def fuzz_server(seed: int, seconds: float, speed: float = 4.0, rate_hz: float = 1500.0) -> dict:
    """The real server hovering while the mix and then mutations of every handled type are sent at it
    for ``seconds`` (half each). Returns the counts and ``problems``."""
    rng = random.Random(seed)
    n_mix = int(rate_hz * seconds / 2)
    mix = malformed_mix(rng, n_mix)
    mutator = Mutator(rng, templates(Bench().autopilot))
    mutated = [mutator.next() for _ in range(n_mix)]
    gcs_port, fuzz_port = free_udp_port(), free_udp_port()
    gcs = Gcs(gcs_port)
    problems: list[str] = []
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{gcs_port}", "--endpoint", f"udpin:127.0.0.1:{fuzz_port}",
                    "--speed", f"{speed:g}") as srv:
            gcs.connect()
            hover = Hover(gcs)
            hover.take_off()
            phases = {}
            for name, data in (("mix", [d.data for d in mix]), ("mutations", mutated)):
                done: list[int] = []
                sender = threading.Thread(target=lambda d=data: done.append(blast(d, fuzz_port, rate_hz)))
                w0 = time.monotonic()
                sender.start()
                while sender.is_alive():
                    hover.pump(0.1)
                w1 = time.monotonic()
                hover.pump(1.5)
                phases[name] = (w0, w1, done[0])
                if srv.proc.poll() is not None:
                    problems.append(f"server died during the {name}: {srv.console()[-3000:]}")
                    break
            alive = srv.proc.poll() is None
            if alive:
                gcs.mav.ping_send(1, 77, 0, 0)
                try:
                    gcs.wait("PING", lambda m: m.seq == 77, timeout_s=5, each=hover)
                except AssertionError:
                    problems.append("no PING answer after the fuzz")
            rc = srv.stop()
            console = srv.console()
    finally:
        gcs.close()
    if not alive:
        problems.append("the server process died")
    elif rc != 0:
        problems.append(f"exit code {rc}")
    result: dict = {"speed": speed, "rate_hz": rate_hz, "mix_by_kind": dict(Counter(d.kind for d in mix)),
                    "mix_bad_expected": sum(d.bad for d in mix), "mutations_by_type": dict(mutator.by_type),
                    "mutations_by_mutation": dict(mutator.by_mutation)}
    if "mix" in phases:
        w0, w1, sent = phases["mix"]
        result["mix_sent"] = sent
        result["mix_speed"] = hover.speed_between(w0, w1)
        result["mix_worst_error_m"] = hover.worst_error_m(w0, w1)
        errors_after_mix = [s.errors_comm for w, s in hover.status if w <= w1 + 1.5]
        result["errors_comm_after_mix"] = errors_after_mix[-1] if errors_after_mix else None
        if abs(result["mix_speed"] - speed) > 0.05 * speed:
            problems.append(f"loop rate not kept during the mix: x{result['mix_speed']:.2f}")
        if result["mix_worst_error_m"] > 0.03:
            problems.append(f"position not held during the mix: {result['mix_worst_error_m']:.3f} m off")
    if "mutations" in phases:
        w0, w1, sent = phases["mutations"]
        result["mutations_sent"] = sent
        result["mutations_speed"] = hover.speed_between(w0, w1)
    result["errors_comm_end"] = hover.status[-1][1].errors_comm if hover.status else None
    result["drop_rate_comm_max"] = max((s.drop_rate_comm for _, s in hover.status), default=None)
    result["statustexts"] = len(gcs.texts)
    result["console_summaries"] = [line.strip() for line in console.splitlines() if "link: " in line]
    result["console_tracebacks"] = console.count("error handling")
    if "Cannot keep up" in console:
        problems.append("the server reported it could not keep up")
    if result["console_tracebacks"]:
        problems.append("handler errors on the server console")
    result["problems"] = problems
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=90.0, help="total wall time (default 90)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speed", type=float, default=4.0, help="the server's --speed")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    print(f"fuzz: seed {args.seed}, {args.seconds:g} s; in process first", flush=True)
    a = fuzz_in_process(args.seed, args.seconds * 0.5)
    _show("in process (mutations of every handled type)", a)
    s = fuzz_server(args.seed, args.seconds * 0.4, speed=args.speed)
    _show("real server (mix, then mutations)", s)
    problems = a["problems"] + s["problems"]
    print(f"fuzz: {time.monotonic() - t0:.0f} s wall, " + ("OK" if not problems else f"{len(problems)} PROBLEMS"))
    for line in problems:
        print(f"  PROBLEM: {line}")
    return 1 if problems else 0


def _show(title: str, result: dict) -> None:
    print(f"== {title}")
    for k, v in result.items():
        if k != "problems":
            print(f"  {k}: {v}")
    sys.stdout.flush()


if __name__ == "__main__":
    sys.exit(main())
