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

from tiltsitl.base.geodesy import Home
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
# every stream of the table: the OUT row, with the context of its vehicle (home, and for the HEARTBEAT
# its armed flag, mode and state)
ROW_STREAMS: tuple[str, ...] = telemetry.STREAMED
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
    with one value per row of ``rows`` (rows of many vehicles, each about its own home); likewise the
    vehicle state the HEARTBEAT shows (``armed``, PX4 ``custom_mode``, MAV_STATE ``system_status``:
    scalars, or arrays of one per row; None: no HEARTBEAT can be built)."""

    home: Home = Home()
    motor_max_rad_s: float | None = None
    gravity_m_s2: float = telemetry.GRAVITY_M_S2
    armed: object = None
    custom_mode: object = None
    system_status: object = None
    values: dict = field(default_factory=dict)   # what the streams of ``pack``'s ``specs`` read, by name

    @property
    def per_row(self) -> bool:
        h = self.home
        return any(np.ndim(v) > 0 for v in (h.lat_deg, h.lon_deg, h.alt_m, self.armed, self.custom_mode,
                                            self.system_status, *self.values.values()))

    @classmethod
    def of_vehicles(cls, contexts: list["RowContext"]) -> "RowContext":
        """One context for rows of many vehicles, row k framed with ``contexts[k]`` (each a vehicle's own,
        of scalars; the top motor speed and gravity the first's: one airframe). A context may leave out
        ``values`` when its rows are asked no stream that reads them (their column holds 0 there)."""
        column = (lambda get: np.array([get(c) for c in contexts]))   # noqa: E731
        first = contexts[0]
        names = dict.fromkeys(name for c in contexts for name in c.values)
        home = Home(column(lambda c: c.home.lat_deg), column(lambda c: c.home.lon_deg),
                              column(lambda c: c.home.alt_m))
        return cls(home, first.motor_max_rad_s, first.gravity_m_s2, column(lambda c: c.armed),
                   column(lambda c: c.custom_mode), column(lambda c: c.system_status),
                   {name: column(lambda c, name=name: c.values.get(name, 0)) for name in names})

    def of_rows(self, index: np.ndarray) -> "RowContext":
        """The context of rows ``index`` (its per-row values taken there)."""
        pick = (lambda v: np.asarray(v)[index] if np.ndim(v) > 0 else v)
        h = self.home
        return RowContext(Home(pick(h.lat_deg), pick(h.lon_deg), pick(h.alt_m)), self.motor_max_rad_s,
                          self.gravity_m_s2, pick(self.armed), pick(self.custom_mode), pick(self.system_status),
                          {k: pick(v) for k, v in self.values.items()})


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


def pack(rows: np.ndarray, jobs: list[Job], context: RowContext = RowContext(),
         specs: dict[str, telemetry.StreamSpec] | None = None) -> Packed:
    """Every job's packets, all framed in one pass (see the module's docstring). ``specs``: the streams
    a job may name, in sending order (default ``messages.STREAMS``; a caller may add streams whose fields
    read ``context.values``)."""
    specs = telemetry.STREAMS if specs is None else specs
    rank = _RANK if specs is telemetry.STREAMS else {name: k for k, name in enumerate(specs)}
    rows = np.asarray(rows, dtype=float)
    used = rows[sorted({job.row for job in jobs})] if jobs else rows[:0]
    with np.errstate(invalid="ignore"):
        safe = not (np.abs(used) >= SAFE_ROW_BOUND).any() and bool(np.isfinite(used[:, _POSE]).all())
    per_row = context.per_row
    ctx = _stream_context(context)
    result = Packed([[] for _ in jobs])
    wanted: dict[str, list[int]] = {}          # stream -> the jobs that ask for it
    for j, job in enumerate(jobs):
        for name in job.names:
            wanted.setdefault(name, []).append(j)
    groups, keys, owners = [], [], []          # per stream: (cls, payloads); sort keys; owning job per message
    for name, job_ids in wanted.items():
        if name not in specs:
            raise ValueError(f"{name} is not a stream of OUT rows (those are {', '.join(specs)})")
        spec = specs[name]
        if not spec.available(ctx):
            raise ValueError(f"{name} needs the airframe's top motor speed (RowContext.motor_max_rad_s)")
        if spec.needs_vehicle_state and context.armed is None:
            raise ValueError(f"{name} needs the vehicle's state (RowContext.armed, custom_mode, system_status)")
        asked = [jobs[j].row for j in job_ids]
        job_ids = np.asarray(job_ids)
        need = np.array(sorted(set(asked)))
        sub = rows[need]
        if per_row:   # the homes and states of the rows asked
            ctx = _stream_context(context.of_rows(need))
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
        keys.append((owner * len(rank) + rank[name]) * 64 + sub_index)
        owners.append(owner)
    if not groups:
        return result
    owner = np.concatenate(owners)
    order = np.argsort(np.concatenate(keys), kind="stable")   # sending order: job, stream, message
    n = len(owner)
    sorted_owner = owner[order]
    index_of: dict[int, int] = {}              # id(mav) -> its link's index, in first-use order
    link_of_job = np.array([index_of.setdefault(id(job.mav), len(index_of)) for job in jobs])
    mavs = [None] * len(index_of)
    for job in jobs:
        mavs[index_of[id(job.mav)]] = job.mav
    link_sorted = link_of_job[sorted_owner]    # each message's link, in sending order
    # each link's messages numbered on from its sequence, in sending order (one sort for every link)
    counts = np.bincount(link_sorted, minlength=len(mavs))
    starts = np.cumsum(counts) - counts
    by_link = np.argsort(link_sorted, kind="stable")
    rank = np.empty(n, dtype=np.int64)
    rank[by_link] = np.arange(n) - np.repeat(starts, counts)
    base = np.array([mav.seq for mav in mavs], dtype=np.int64)
    signs = [_signs(mav) for mav in mavs]
    seq, sysid, compid, flags = (np.empty(n, dtype=np.int64) for _ in range(4))
    seq[order] = base[link_sorted] + rank
    sysid[order] = np.array([mav.srcSystem for mav in mavs], dtype=np.int64)[link_sorted]
    compid[order] = np.array([mav.srcComponent for mav in mavs], dtype=np.int64)[link_sorted]
    flags[order] = np.where(np.array(signs)[link_sorted], MAVLINK_IFLAG_SIGNED, 0)
    for li, mav in enumerate(mavs):
        mav.seq = int(base[li] + counts[li]) % tlog.SEQ_MODULO
    frames, ends = tlog.frame_matrix(groups, seq, sysid, compid, suffix_bytes=SIGNATURE_BYTES, incompat_flags=flags)
    frames, ends = frames[order], ends[order]
    for li, mav in enumerate(mavs):
        if signs[li]:   # in sending order: each signature's timestamp one on from the last
            for i in by_link[starts[li]:starts[li] + counts[li]].tolist():
                ends[i] = _sign(frames[i], int(ends[i]), mav.signing)
    blob = tlog.cut_rows(frames, ends)
    offsets = np.concatenate([[0], np.cumsum(ends)]).tolist()
    cut = [blob[a:b] for a, b in zip(offsets, offsets[1:])]
    bounds = np.searchsorted(sorted_owner, np.arange(len(jobs) + 1)).tolist()   # sending order is by job
    result.packets = [cut[bounds[j]:bounds[j + 1]] for j in range(len(jobs))]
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


def _stream_context(context: RowContext) -> telemetry.StreamContext:
    """The streams' context of ``context``'s rows (a state left None: a HEARTBEAT is refused before)."""
    return telemetry.StreamContext(context.home, context.motor_max_rad_s, context.gravity_m_s2,
                                   False if context.armed is None else context.armed,
                                   0 if context.custom_mode is None else context.custom_mode,
                                   0 if context.system_status is None else context.system_status, context.values)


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
