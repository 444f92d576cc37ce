"""A compiled scan of many datagrams' MAVLink 2 frame headers, for a listener that must keep up with a
thousand vehicles' telemetry on a 2-core machine without taking a core from what it measures.

The listener receives datagrams back to back into one byte buffer (``Receiver``); ``scan`` walks
every frame of every datagram in one numba call: it counts the frames, the frames lost (gaps in each
sender's sequence numbers: per listening socket and system id, kept from call to call), and hands back
the time_boot_ms of every frame of one message id (the vehicles' clocks) with its sender and one float32
field of it (LOCAL_POSITION_NED's z: is the vehicle in the air).
"""

from __future__ import annotations

import socket

import numba as nb
import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import wire

HEADER = wire.V2_HEADER_BYTES
TRAILER = wire.CHECKSUM_BYTES
SIGNATURE = wire.SIGNATURE_BYTES
MAGIC = wire.V2_MAGIC
SIGNED = mavlink.MAVLINK_IFLAG_SIGNED
BUFFER_BYTES = 1 << 24


@nb.njit(cache=True)
def scan(buf, ends, sources, last_seq, clock_msgid, value_offset, out_source, out_sysid, out_boot_ms, out_value):
    """Frames of the datagrams in ``buf`` (datagram d ends at ``ends[d]``, came on socket ``sources[d]``).
    ``last_seq[source, sysid]``: the last sequence number seen (-1: none yet), updated. Writes the
    (source, sysid, time_boot_ms, the float32 at payload byte ``value_offset``) of each ``clock_msgid``
    frame into the ``out_*`` arrays. Returns (frames, lost, clock frames written)."""
    frames, lost, clocks = 0, 0, 0
    start = 0
    for d in range(ends.shape[0]):
        i, end, src = start, ends[d], sources[d]
        while i + HEADER <= end and buf[i] == MAGIC:
            length, incompat, seq, sysid = buf[i + 1], buf[i + 2], buf[i + 4], buf[i + 5]
            msgid = buf[i + 7] | (buf[i + 8] << 8) | (buf[i + 9] << 16)
            before = last_seq[src, sysid]
            if before >= 0:
                lost += (seq - before - 1) % 256
            last_seq[src, sysid] = seq
            frames += 1
            if msgid == clock_msgid and clocks < out_boot_ms.shape[0]:
                p = i + HEADER
                ms = 0
                for b in range(4):   # the leading uint32, its zero bytes maybe truncated
                    if b < length:
                        ms |= np.int64(buf[p + b]) << (8 * b)
                bits = np.uint32(0)
                for b in range(4):
                    if value_offset + b < length:
                        bits |= np.uint32(buf[p + value_offset + b]) << np.uint32(8 * b)
                out_value[clocks] = np.array([bits], dtype=np.uint32).view(np.float32)[0]
                out_source[clocks], out_sysid[clocks], out_boot_ms[clocks] = src, sysid, ms
                clocks += 1
            i += HEADER + length + TRAILER + (SIGNATURE if incompat & SIGNED else 0)
        start = end
    return frames, lost, clocks


class Receiver:
    """Datagrams of several non-blocking sockets received back to back into one buffer, then scanned."""

    def __init__(self, socks: list[socket.socket], clock_msgid: int, value_offset: int = 0):
        self.socks = socks
        self.clock_msgid = clock_msgid
        self.value_offset = value_offset
        self.buf = np.empty(BUFFER_BYTES, dtype=np.uint8)
        self._view = memoryview(self.buf)
        self.last_seq = np.full((len(socks), 256), -1, dtype=np.int64)
        self.peers: dict[int, tuple] = {}      # socket index -> the first sender heard there

    def drain(self, ready) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Everything waiting on the ``ready`` sockets: (frames, lost, source, sysid, time_boot_ms, value)."""
        ends, sources, used = [], [], 0
        for k, sock in enumerate(self.socks):
            if sock not in ready:
                continue
            while used + 65536 <= BUFFER_BYTES:
                try:
                    n, peer = sock.recvfrom_into(self._view[used:], 65536)
                except BlockingIOError:
                    break
                self.peers.setdefault(k, peer)
                used += n
                ends.append(used)
                sources.append(k)
        if not ends:
            empty = np.empty(0, dtype=np.int64)
            return 0, 0, empty, empty, empty, np.empty(0)
        most = used // (HEADER + TRAILER) + 1   # no more frames than that fit
        out = (*(np.empty(most, dtype=np.int64) for _ in range(3)), np.empty(most))
        frames, lost, clocks = scan(self.buf, np.array(ends, dtype=np.int64), np.array(sources, dtype=np.int64),
                                    self.last_seq, self.clock_msgid, self.value_offset, *out)
        return frames, lost, out[0][:clocks], out[1][:clocks], out[2][:clocks], out[3][:clocks]
