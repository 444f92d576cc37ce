"""Live telemetry of OUT rows packed into MAVLink 2 frames in one numpy pass, for many links at once.

The live links' counterpart of the ``.tlog`` encoder (``tlog.frame_matrix`` frames both): a ``Job``
asks for some streams of one OUT row on one link; ``pack`` builds every stream's fields once for all
the rows asked (``messages.STREAMS``' vectorised fields), frames every message of every job in one byte
matrix (one checksum pass), numbers each link's packets from its pymavlink ``MAVLink`` object's
sequence (and moves it on, as pymavlink's own ``send`` would) and, where that object signs, sets the
signed flag and appends the MAVLink 2 signature with its signing state's link id and timestamp
(advanced by one per packet). The bytes equal pymavlink's packing of the same messages in the same
order, packet for packet.

A row no message can carry (an integer field out of its range, a float beyond float32: pymavlink's
``struct`` would raise) is left out of that stream and reported in ``Packed.failed``.
"""

from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass, field

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import wire
from tiltsitl.telemetry import messages as telemetry
from tiltsitl.telemetry import tlog

MAVLINK_IFLAG_SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
SIGNATURE_BYTES = wire.SIGNATURE_BYTES   # link id (1), timestamp (6, 10 us since 2015), SHA-256 prefix (6)
_SIG_HASH_BYTES = 6
_FLOAT32_MAX = float(np.finfo(np.float32).max)
# Rows whose values all stay below this (NaN allowed) and whose pose is finite make messages that every
# field can carry (positions within 1000 km of home, times within 11 days): the field by field check
# (``carriable``) is needed only beyond.
SAFE_ROW_BOUND = 1e6
_POSE = np.concatenate([np.arange(OUT.size)[OUT[name]] for name in ("pos_ned_m", "vel_ned_m_s", "quat")])
# the streams whose content is the OUT row alone (HEARTBEAT and HOME_POSITION carry the vehicle's
# modes and parameters, and stay with the one-message builders)
ROW_STREAMS: tuple[str, ...] = tuple(n for n in telemetry.STREAMED if n not in ("HEARTBEAT", "HOME_POSITION"))
_RANK = {name: k for k, name in enumerate(telemetry.STREAMED)}


@dataclass(frozen=True)
class Job:
    """Streams ``names`` (of ROW_STREAMS, sent in STREAMED order) of row ``row`` on the link whose
    pymavlink object is ``mav`` (its srcSystem, srcComponent, seq and signing are used)."""

    mav: object
    row: int
    names: tuple[str, ...]


@dataclass
class Packed:
    """Per job, its packets in sending order; ``failed``: stream name -> rows left out."""

    packets: list[list[bytes]]
    failed: dict[str, int] = field(default_factory=dict)


@dataclass(frozen=True)
class RowContext:
    """What the row builders need beyond the rows. ``home``: one for every row, or a Home of arrays
    with one value per row of ``rows`` (rows of many vehicles, each about its own home)."""

    home: telemetry.Home = telemetry.Home()
    motor_max_rad_s: float | None = None
    gravity_m_s2: float = telemetry.GRAVITY_M_S2


def carriable(cls, fields: dict[str, np.ndarray], n: int) -> np.ndarray:
    """(n,) bool: message i has every field within its wire type (what pymavlink's struct would pack)."""
    ok = np.ones(n, dtype=bool)
    dtype = tlog.payload_dtype(cls)
    for name in cls.fieldnames:
        kind = dtype[name].base
        v = np.asarray(fields[name])
        if kind.kind in "iu":
            info = np.iinfo(kind)
            bad = ~np.isfinite(v) if v.dtype.kind == "f" else np.zeros(v.shape, dtype=bool)
            with np.errstate(invalid="ignore"):
                bad = bad | (v < info.min) | (v > info.max)
        elif kind.kind == "f" and kind.itemsize == 4:
            with np.errstate(invalid="ignore"):
                bad = np.isfinite(v) & (np.abs(v) > _FLOAT32_MAX)
        else:
            continue
        bad = np.broadcast_to(bad, (n,) + bad.shape[1:]) if bad.ndim else np.full(n, bool(bad))
        ok &= ~bad.reshape(n, -1).any(axis=1)
    return ok


def pack(rows: np.ndarray, jobs: list[Job], context: RowContext = RowContext()) -> Packed:
    """Every job's packets, all framed in one pass (see the module's docstring)."""
    rows = np.asarray(rows, dtype=float)
    used = rows[sorted({job.row for job in jobs})] if jobs else rows[:0]
    with np.errstate(invalid="ignore"):
        safe = not (np.abs(used) >= SAFE_ROW_BOUND).any() and bool(np.isfinite(used[:, _POSE]).all())
    per_row_home = np.ndim(context.home.lat_deg) > 0
    ctx = _stream_context(context.home, context)
    result = Packed([[] for _ in jobs])
    wanted: dict[str, list[int]] = {}          # stream -> the jobs that ask for it
    for j, job in enumerate(jobs):
        for name in job.names:
            wanted.setdefault(name, []).append(j)
    groups, keys, owners = [], [], []          # per stream: (cls, payloads); sort keys; owning job per message
    for name, job_ids in wanted.items():
        if name not in ROW_STREAMS:
            raise ValueError(f"{name} is not a stream of OUT rows (those are {', '.join(ROW_STREAMS)})")
        spec = telemetry.STREAMS[name]
        if not spec.available(ctx):
            raise ValueError(f"{name} needs the airframe's top motor speed (RowContext.motor_max_rad_s)")
        asked = [jobs[j].row for j in job_ids]
        job_ids = np.asarray(job_ids)
        need = np.array(sorted(set(asked)))
        sub = rows[need]
        if per_row_home:   # the homes of the rows asked
            h = context.home
            ctx = _stream_context(telemetry.Home(*(np.asarray(v)[need] for v in (h.lat_deg, h.lon_deg, h.alt_m))),
                                  context)
        t = sub[:, OUT.time_s]
        cls, per_row = spec.cls, spec.per_row
        fields = spec.fields(sub, telemetry.boot_ms_of(t), telemetry.usec_of(t), ctx)
        payloads = tlog.encode_payloads(cls, fields, len(need) * per_row).reshape(len(need), per_row, -1)
        k = np.searchsorted(need, asked)
        if not safe:
            good = carriable(cls, fields, len(need) * per_row).reshape(len(need), per_row).all(axis=1)[k]
            if not good.all():
                result.failed[name] = int((~good).sum())
            job_ids, k = job_ids[good], k[good]
        if not len(k):
            continue
        groups.append((cls, payloads[k].reshape(len(k) * per_row, -1)))
        owner = np.repeat(job_ids, per_row) if per_row > 1 else job_ids
        sub_index = np.tile(np.arange(per_row), len(k)) if per_row > 1 else 0
        keys.append((owner * len(_RANK) + _RANK[name]) * 64 + sub_index)
        owners.append(owner)
    if not groups:
        return result
    owner = np.concatenate(owners)
    order = np.argsort(np.concatenate(keys), kind="stable")   # sending order: job, stream, message
    n = len(owner)
    seq, sysid, compid, flags = (np.empty(n, dtype=np.int64) for _ in range(4))
    sorted_owner = owner[order]
    index_of: dict[int, int] = {}              # id(mav) -> its link's index, in first-use order
    link_of_job = np.array([index_of.setdefault(id(job.mav), len(index_of)) for job in jobs])
    mavs = {index_of[id(job.mav)]: job.mav for job in jobs}
    link_sorted = link_of_job[sorted_owner]
    for li, mav in mavs.items():
        mine = np.flatnonzero(link_sorted == li)
        seq[order[mine]] = mav.seq + np.arange(len(mine))
        mav.seq = (mav.seq + len(mine)) % tlog.SEQ_MODULO
        sysid[order[mine]] = mav.srcSystem
        compid[order[mine]] = mav.srcComponent
        flags[order[mine]] = MAVLINK_IFLAG_SIGNED if _signs(mav) else 0
    frames, ends = tlog.frame_matrix(groups, seq, sysid, compid, suffix_bytes=SIGNATURE_BYTES, incompat_flags=flags)
    frames, ends = frames[order], ends[order]
    for li, mav in mavs.items():
        if _signs(mav):
            for i in np.flatnonzero(link_sorted == li):
                ends[i] = _sign(frames[i], int(ends[i]), mav.signing)
    blob = tlog.cut_rows(frames, ends)
    offsets = np.concatenate([[0], np.cumsum(ends)]).tolist()
    packets = result.packets
    for i, j in enumerate(sorted_owner.tolist()):
        packets[j].append(blob[offsets[i]:offsets[i + 1]])
    return result


def pack_payloads(cls, payloads: np.ndarray, mav) -> list[bytes]:
    """Packets of messages of type ``cls`` (untruncated payloads (m, L), ``tlog.encode_payloads``) on the
    link of ``mav``, numbered and (if it signs) signed as pymavlink's ``send`` would, in row order."""
    n = len(payloads)
    if n == 0:
        return []
    seq = mav.seq + np.arange(n)
    mav.seq = (mav.seq + n) % tlog.SEQ_MODULO
    signs = _signs(mav)
    frames, ends = tlog.frame_matrix([(cls, payloads)], seq, mav.srcSystem, mav.srcComponent,
                                     suffix_bytes=SIGNATURE_BYTES, incompat_flags=MAVLINK_IFLAG_SIGNED if signs else 0)
    if signs:
        for i in range(n):
            ends[i] = _sign(frames[i], int(ends[i]), mav.signing)
    blob = tlog.cut_rows(frames, ends)
    offsets = np.concatenate([[0], np.cumsum(ends)]).tolist()
    return [blob[offsets[i]:offsets[i + 1]] for i in range(n)]


def _stream_context(home: telemetry.Home, context: RowContext) -> telemetry.StreamContext:
    """The streams' context about ``home`` (the HEARTBEAT's vehicle state unused: it is not a row stream)."""
    return telemetry.StreamContext(home, context.motor_max_rad_s, context.gravity_m_s2, armed=False, custom_mode=0,
                                   system_status=0)


def _signs(mav) -> bool:
    signing = getattr(mav, "signing", None)
    return bool(signing is not None and signing.sign_outgoing and signing.secret_key is not None)


def _sign(frame: np.ndarray, end: int, signing) -> int:
    """Append link id, timestamp and signature at ``end`` (pymavlink's sign_packet); the new end."""
    tail = struct.pack("<BQ", signing.link_id, signing.timestamp)[:SIGNATURE_BYTES - _SIG_HASH_BYTES]
    frame[end:end + len(tail)] = np.frombuffer(tail, dtype=np.uint8)
    end += len(tail)
    digest = hashlib.sha256(signing.secret_key + frame[:end].tobytes()).digest()[:_SIG_HASH_BYTES]
    frame[end:end + _SIG_HASH_BYTES] = np.frombuffer(digest, dtype=np.uint8)
    signing.timestamp += 1
    return end + _SIG_HASH_BYTES
