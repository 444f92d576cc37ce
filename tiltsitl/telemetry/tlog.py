"""Telemetry logs in the standard ``.tlog`` format: per packet an 8-byte big-endian timestamp
(microseconds since the Unix epoch), then the raw MAVLink 2 packet. MAVProxy, QGroundControl and
pymavlink's ``mavutil.mavlink_connection`` / ``mavlogdump.py`` read it.

* ``TlogWriter``: append packets as they are sent (the SITL's wire log).
* ``encode_headless`` / ``write_headless``: the telemetry a vehicle would have sent over the wire
  during a whole headless run, encoded for all rows at once with numpy (the byte stream equals
  pymavlink's own packing, packet for packet, sequence numbers included).
* ``read_messages``: every message of a .tlog (ours, MAVProxy's, QGroundControl's), the one reader of
  the log's readers (flight data, mission markers, replay), with the errors a person can act on.
"""

from __future__ import annotations

import functools
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numba as nb
import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.geodesy import Home
from tiltsitl.base.layout import OUT
from tiltsitl.mavlink import modes
from tiltsitl.mavlink.wire import CHECKSUM_BYTES, V2_HEADER_BYTES
from tiltsitl.telemetry import messages as telemetry

TIMESTAMP_BYTES = 8
SEQ_MODULO = 256
FLUSH_INTERVAL_S = 0.5     # a process killed outright loses at most this much (plus one loop) of its log
BUFFER_BYTES = 1 << 20     # between flushes the records wait here (the flush interval, not the buffer, bounds the loss)
_CRC_FIRST = 1               # the CRC covers the header after the magic byte, the payload, then CRC_EXTRA
_RATE_EPS = 1e-6             # tolerance of "this row is due" against float time stamps
MIN_RECORD_SHARE = 0.5       # a file less than half of which decodes as records is not a .tlog (random bytes
                             # decode a stray packet now and then; a truncated or damaged log is mostly records)


class TlogError(OSError):
    """A .tlog could not be opened or written (the message names the file and the cause)."""


class TlogWriter:
    """Append-only .tlog file. ``write(packet, time_us)`` writes one record; the file is flushed to the
    operating system every ``flush_interval_s`` while writes come in (``flush_if_due`` for a writer
    whose writes may pause), and on ``flush``/``close``, so a process killed outright leaves a log
    that is whole but for its last half second (a record cut short at the end, which readers skip).
    Usable as a context manager."""

    def __init__(self, path: str | Path, flush_interval_s: float = FLUSH_INTERVAL_S):
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        try:
            self._file = open(self.path, "wb", buffering=BUFFER_BYTES)
        except OSError as e:
            raise TlogError(e.errno, f"cannot create tlog {self.path}: {e.strerror}") from e
        self._last_flush = time.monotonic()

    def write(self, packet: bytes, time_us: int) -> None:
        """One record: the timestamp (us since the epoch) and one raw MAVLink packet."""
        self.write_records(int(time_us).to_bytes(TIMESTAMP_BYTES, "big") + bytes(packet))

    def write_records(self, data: bytes) -> None:
        """Bytes that already hold whole records (timestamp + packet, as ``encode_headless`` makes)."""
        self._io(self._file.write, data)
        self.flush_if_due()

    def flush_if_due(self) -> None:
        """Flush if the last flush is ``flush_interval_s`` old."""
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def flush(self) -> None:
        self._io(self._file.flush)
        self._last_flush = time.monotonic()

    def close(self) -> None:
        if self._file.closed:
            return
        try:
            self.flush()
        finally:
            try:
                self._file.close()
            except OSError:
                pass  # the flush above already reported the failure

    def _io(self, fn, *args):
        if self._file.closed:
            raise TlogError(f"tlog {self.path} is closed")
        try:
            return fn(*args)
        except OSError as e:
            raise TlogError(e.errno, f"cannot write tlog {self.path}: {e.strerror}") from e

    def __enter__(self) -> "TlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- payloads of many messages at once ---------------------------------------------------------

_NUMPY_TYPE = {"B": "u1", "b": "i1", "H": "<u2", "h": "<i2", "I": "<u4", "i": "<i4", "Q": "<u8", "q": "<i8",
               "f": "<f4", "d": "<f8", "c": "S1"}


@functools.lru_cache(maxsize=None)
def payload_dtype(cls) -> np.dtype:
    """The packed little-endian wire layout of a pymavlink message class as a numpy structured dtype."""
    tokens = re.findall(r"(\d*)([a-zA-Z])", cls.unpacker.format.lstrip("<"))
    if len(tokens) != len(cls.ordered_fieldnames):
        raise ValueError(f"cannot map the format {cls.unpacker.format!r} of {cls.msgname} onto its fields")
    fields = []
    for (count, code), name, array_length in zip(tokens, cls.ordered_fieldnames, cls.array_lengths):
        if code == "s":
            fields.append((name, f"S{count}"))
        elif array_length:
            fields.append((name, _NUMPY_TYPE[code], (array_length,)))
        else:
            fields.append((name, _NUMPY_TYPE[code]))
    dtype = np.dtype(fields)
    if dtype.itemsize != cls.unpacker.size:
        raise ValueError(f"{cls.msgname}: numpy layout {dtype.itemsize} bytes, pymavlink {cls.unpacker.size}")
    return dtype


def encode_payloads(cls, fields: dict[str, np.ndarray], n: int) -> np.ndarray:
    """(n, payload length) uint8: the untruncated payloads of n messages of type ``cls``."""
    arr = np.zeros(n, dtype=payload_dtype(cls))
    for name in cls.fieldnames:
        arr[name] = fields[name]
    return arr.view(np.uint8).reshape(n, arr.dtype.itemsize)


def truncated_lengths(payloads: np.ndarray) -> np.ndarray:
    """MAVLink 2 payload lengths after stripping trailing zero bytes (at least 1 byte stays): the
    largest 1-based position of a non-zero byte in each row (payloads are at most 255 bytes)."""
    position = np.arange(1, payloads.shape[1] + 1, dtype=np.uint8)
    return np.maximum(np.max((payloads != 0) * position, axis=1), 1).astype(np.int64)


# --- CRC-16/MCRF4XX (MAVLink's X.25 checksum), column by column over many packets ---------------

CRC_INIT = 0xFFFF


def crc_step(crc, byte):
    """One byte of MAVLink's reference checksum update (checksum.h), on ints or numpy arrays."""
    tmp = (byte ^ crc) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


def _crc_table() -> np.ndarray:
    """crc' = (crc >> 8) ^ T8[(crc ^ b) & 0xFF]: the reference update, tabulated over one byte."""
    return crc_step(np.arange(256, dtype=np.uint32), 0).astype(np.uint16)


_CRC_T8 = _crc_table().astype(np.int64)


@nb.njit(cache=True, nogil=True)
def _crc_rows(data, lengths, table, out):
    for i in range(data.shape[0]):
        crc = CRC_INIT
        for j in range(lengths[i]):
            crc = (crc >> 8) ^ table[(crc ^ data[i, j]) & 0xFF]
        out[i] = crc


def crc_many(data: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The checksum of data[i, :lengths[i]] for every row i of a uint8 matrix (compiled: a table
    lookup per byte, whatever the number of rows)."""
    lengths = np.ascontiguousarray(lengths, dtype=np.int64)
    if len(lengths) and int(lengths.max()) > data.shape[1]:
        raise ValueError(f"a length {int(lengths.max())} beyond the {data.shape[1]} columns")
    crc = np.empty(len(lengths), dtype=np.uint16)
    _crc_rows(np.ascontiguousarray(data, dtype=np.uint8), lengths, _CRC_T8, crc)
    return crc


# --- a whole headless run ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Stream:
    """Messages of one type sent at some rows of a log: ``fields`` hold one value per sent message."""

    cls: type
    rows: np.ndarray               # per message: the log row at which it is sent (non-decreasing)
    slot: np.ndarray               # per message: its place among all messages sent at that row
    fields: dict[str, np.ndarray]


def due_rows(time_s: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the rows at which a message streamed at ``rate_hz`` goes out: the first row at or
    after each multiple of the period (every row when the rate is at or above the log's)."""
    t = np.asarray(time_s, dtype=float)
    if rate_hz <= 0 or len(t) == 0:
        return np.zeros(0, dtype=np.int64)
    tick = np.floor(t * rate_hz + _RATE_EPS)
    return np.flatnonzero(np.concatenate([[True], np.diff(tick) > 0]))


def headless_streams(log_rows: np.ndarray, *, rates_hz: dict[str, float] | None = None,
                     home: Home = Home(), motor_max_rad_s: float | None = None,
                     gravity_m_s2: float = telemetry.GRAVITY_M_S2, armed: bool = True,
                     custom_mode: int = modes.OFFBOARD,
                     system_status: int = mavlink.MAV_STATE_ACTIVE) -> list[Stream]:
    """The streams of telemetry.STREAMED (in that order; DEBUG_VECT: one of each DEBUG_VECTS) that a
    vehicle sends during the run ``log_rows``, at ``rates_hz`` (defaults telemetry.DEFAULT_RATE_HZ;
    a rate of 0 drops the stream). SERVO_OUTPUT_RAW needs ``motor_max_rad_s`` and is left out without."""
    rows = np.asarray(log_rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != OUT.size:
        raise ValueError(f"log rows must be (R, {OUT.size}), got shape {rows.shape}")
    rates = {**telemetry.DEFAULT_RATE_HZ, **(rates_hz or {})}
    unknown = set(rates) - set(telemetry.STREAMED)
    if unknown:
        raise ValueError(f"unknown telemetry streams {sorted(unknown)}; known: {', '.join(telemetry.STREAMED)}")
    ctx = telemetry.StreamContext(home, motor_max_rad_s, gravity_m_s2, armed, custom_mode, system_status)
    time_s = rows[:, OUT.time_s]
    sampled: dict[float, tuple] = {}  # rate -> (row indices, rows, time_boot_ms, time_usec), shared by streams
    streams, slot = [], 0
    for name, spec in telemetry.STREAMS.items():
        if not spec.available(ctx):
            continue
        rate = rates[name]
        if rate not in sampled:
            idx = due_rows(time_s, rate)
            sampled[rate] = (idx, rows[idx], telemetry.boot_ms_of(time_s[idx]), telemetry.usec_of(time_s[idx]))
        idx, sub, ms, us = sampled[rate]
        per_row = spec.per_row
        streams.append(Stream(spec.cls, np.repeat(idx, per_row), np.tile(np.arange(slot, slot + per_row), len(idx)),
                              spec.fields(sub, ms, us, ctx)))
        slot += per_row
    return streams


def frame_matrix(groups: list[tuple[type, np.ndarray]], seq: np.ndarray, system_id, component_id, *,
                 prefix_bytes: int = 0, suffix_bytes: int = 0, incompat_flags: int = 0
                 ) -> tuple[np.ndarray, np.ndarray]:
    """MAVLink 2 frames of many messages laid out as rows of one byte matrix, checksummed together.

    ``groups``: (message class, untruncated payloads (m, L) uint8) in row order; ``seq``, ``system_id``
    (scalar or per row) number and address them. Each row holds ``prefix_bytes`` free bytes (a .tlog
    timestamp), the header, the zero-truncated payload and the CRC (covering ``incompat_flags``),
    then room for ``suffix_bytes`` (a signature). Returns (frames, end) with end[i] the column just
    past row i's CRC; the rows are not cut to their lengths."""
    sizes = [len(payload) for _, payload in groups]
    n = sum(sizes)
    body = prefix_bytes + V2_HEADER_BYTES  # magic, len, incompat, compat, seq, sysid, compid, msgid (3)
    widest = max(payload.shape[1] for _, payload in groups)
    frames = np.zeros((n, body + widest + CHECKSUM_BYTES + suffix_bytes), dtype=np.uint8)
    start = 0
    for _, payload in groups:
        frames[start:start + len(payload), body:body + payload.shape[1]] = payload
        start += len(payload)
    plen = truncated_lengths(frames[:, body:body + widest])
    every = np.arange(n)
    msgid = np.repeat(np.array([int(cls.id) for cls, _ in groups], dtype="<u4"), sizes)
    frames[:, prefix_bytes + 7:body] = msgid.view(np.uint8).reshape(n, 4)[:, :3]
    frames[every, body + plen] = np.repeat([cls.crc_extra for cls, _ in groups], sizes)  # where the CRC goes
    header = frames[:, prefix_bytes:body]
    header[:, 0] = mavlink.PROTOCOL_MARKER_V2
    header[:, 1] = plen
    header[:, 2] = incompat_flags
    header[:, 4] = np.asarray(seq) % SEQ_MODULO
    header[:, 5] = system_id
    header[:, 6] = component_id
    crc = crc_many(frames[:, prefix_bytes + _CRC_FIRST:], V2_HEADER_BYTES - _CRC_FIRST + plen + 1)
    frames[every, body + plen] = crc & 0xFF
    frames[every, body + plen + 1] = crc >> 8
    return frames, body + plen + CHECKSUM_BYTES


def cut_rows(frames: np.ndarray, ends: np.ndarray) -> bytes:
    """The rows of a frame matrix, each cut at its end column, one after the other."""
    cols = np.arange(frames.shape[1], dtype=np.uint16)
    return frames[cols < np.asarray(ends, dtype=np.uint16)[:, None]].tobytes()


def encode_streams(streams: list[Stream], record_time_us: np.ndarray, *, system_id: int = 1,
                   component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1, first_seq: int = 0) -> bytes:
    """.tlog records of every message of ``streams``, ordered by row, then by slot; sequence numbers
    run over all of them from ``first_seq``. ``record_time_us`` (per log row) stamps the records.

    All records are laid out as rows of one byte matrix (stream by stream, ``frame_matrix``), then
    put in sending order and cut to their lengths."""
    streams = [s for s in streams if len(s.rows)]
    if not streams:
        return b""
    stamps = np.asarray(record_time_us, dtype=np.int64)
    n = sum(len(s.rows) for s in streams)
    n_slots = 1 + max(int(s.slot.max()) for s in streams)
    keys = np.concatenate([s.rows.astype(np.int64) * n_slots + s.slot for s in streams])
    send_order = np.argsort(keys, kind="stable")
    seq = np.empty(n, dtype=np.int64)
    seq[send_order] = first_seq + np.arange(n)
    groups = [(s.cls, encode_payloads(s.cls, s.fields, len(s.rows))) for s in streams]
    frames, ends = frame_matrix(groups, seq, system_id, component_id, prefix_bytes=TIMESTAMP_BYTES)
    record_rows = np.concatenate([s.rows for s in streams])
    frames[:, :TIMESTAMP_BYTES] = stamps[record_rows].astype(">u8").view(np.uint8).reshape(-1, TIMESTAMP_BYTES)
    return cut_rows(frames[send_order], ends[send_order])


def encode_headless(log_rows: np.ndarray, *, system_id: int = 1, component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1,
                    start_time_us: int = 0, **stream_options) -> bytes:
    """The .tlog bytes of a headless run: ``headless_streams(log_rows, **stream_options)`` stamped
    ``start_time_us`` + sim time, with time_boot_ms = sim time."""
    rows = np.asarray(log_rows, dtype=float)
    streams = headless_streams(rows, **stream_options)  # checks the shape of rows
    stamps = start_time_us + telemetry.usec_of(rows[:, OUT.time_s])
    return encode_streams(streams, stamps, system_id=system_id, component_id=component_id)


def write_headless(path: str | Path, log_rows: np.ndarray, *, system_id: int = 1,
                   component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1, start_time_us: int | None = None,
                   rates_hz: dict[str, float] | None = None, home: Home = Home(),
                   motor_max_rad_s: float | None = None, gravity_m_s2: float = telemetry.GRAVITY_M_S2,
                   armed: bool = True, custom_mode: int = modes.OFFBOARD,
                   system_status: int = mavlink.MAV_STATE_ACTIVE) -> int:
    """Write the telemetry of a whole headless run (rows (R, OUT.size) of the core's log) to the .tlog
    ``path``: the streams of telemetry.STREAMED at ``rates_hz`` (see headless_streams), from system
    ``system_id`` component ``component_id``, time_boot_ms = sim time, record timestamps
    ``start_time_us`` (default: now) + sim time. Returns the number of bytes written."""
    if start_time_us is None:
        start_time_us = time.time_ns() // 1000
    data = encode_headless(log_rows, system_id=system_id, component_id=component_id, start_time_us=start_time_us,
                           rates_hz=rates_hz, home=home, motor_max_rad_s=motor_max_rad_s, gravity_m_s2=gravity_m_s2,
                           armed=armed, custom_mode=custom_mode, system_status=system_status)
    with TlogWriter(path) as w:
        w.write_records(data)
    return len(data)


def read_messages(path: str | Path) -> Iterator:
    """Every decodable MAVLink message of the .tlog at ``path``, in file order (``msg._timestamp``: its
    record's time, Unix seconds). Damaged records are skipped, so a truncated or partly corrupted log
    reads up to and around the damage. A missing path is FileNotFoundError (pymavlink would open it as a
    serial port); a file that is not a .tlog (random bytes, text: less than MIN_RECORD_SHARE of it
    decodes as records) is ValueError, raised once the file has been read through."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no such tlog: {path}")
    size = path.stat().st_size
    # the sequential reader: pymavlink's default for a file (mavmmaplog) indexes the whole file first and
    # fails with an AttributeError on bytes that are not a log
    conn = mavutil.mavlogfile(str(path), robust_parsing=True)
    record_bytes = 0
    try:
        while (msg := conn.recv_msg()) is not None:
            if msg.get_type() == "BAD_DATA":
                continue
            record_bytes += TIMESTAMP_BYTES + len(msg.get_msgbuf())
            yield msg
    finally:
        conn.close()
    if size == 0:
        raise ValueError(f"{path} is empty: no .tlog records")
    if record_bytes < MIN_RECORD_SHARE * size:
        raise ValueError(f"{path} is not a .tlog: {record_bytes} of its {size} bytes are MAVLink records")
