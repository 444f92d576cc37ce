"""MAVLink 2 framing for the SITL: packing with one packet sequence per link, tolerant parsing.

The vehicle's per-link state over these (``Channel``) is the SITL's: ``tiltsitl.sitl.protocol.channel``.

Parsing is hostile-input safe: MAVLink 1 and 2 packets are taken, whatever else is dropped and counted
by kind (``checks.KINDS``): junk bytes, bad CRCs, unknown message ids (pymavlink passes them through
undecoded), payloads longer than their message or MAVLink 1 payloads shorter than it (pymavlink would
silently cut or zero-pad them), bad flags, and packets cut short by the end of their datagram. Over
UDP a datagram holds whole packets, so what is left at its end is dropped there and never glued to the
next datagram.
"""

from __future__ import annotations

import functools
import inspect
import re
import struct
from collections.abc import Iterator

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import checks, wire
from tiltsitl.mavlink.wire import V1_MAGIC


class Packer:
    """Encodes messages as MAVLink 2 packets from (system_id, component_id), numbering them."""

    def __init__(self, system_id: int, component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1):
        self._packet = b""
        # pymavlink's own send() numbers and frames the packet, then hands it to write()
        self._mav = mavlink.MAVLink(self, srcSystem=system_id, srcComponent=component_id)

    def write(self, packet: bytes) -> None:
        self._packet = packet

    def encode(self, msg) -> bytes:
        self._mav.send(msg)
        return self._packet

    @property
    def mav(self):
        """The pymavlink MAVLink object that numbers (and, with a key, signs) the packets."""
        return self._mav

    @property
    def system_id(self) -> int:
        return self._mav.srcSystem

    @system_id.setter
    def system_id(self, value: int) -> None:
        self._mav.srcSystem = int(value)


class Parser:
    """Datagrams -> messages. Bad packets are counted, never raised: ``errors`` counts them (a bad
    stretch between two good packets once, see ``checks``), ``by_kind`` by kind, ``good`` the packets
    taken. ``mav`` is the pymavlink state (its signing setup applies to what is parsed)."""

    def __init__(self):
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.errors = 0
        self.good = 0
        self.by_kind: dict[str, int] = {}

    def parse(self, data: bytes) -> list:
        """The good messages of one datagram, in order."""
        return list(self.messages(data))

    def messages(self, data: bytes) -> Iterator:
        """The good messages of one datagram, decoded one at a time as they are taken (so that a
        datagram packed with packets can be handled a few at a time). Take them all before the next
        datagram of this parser."""
        mav = self.mav
        in_bad = False   # within a bad stretch (it is counted once)
        chunk = data
        while True:
            try:
                msg = mav.parse_char(chunk)
            except Exception:  # noqa: BLE001 - pymavlink raises many kinds on hostile input
                kind, msg = checks.MALFORMED, None
                self._drop_rest()
            else:
                kind = None if msg is None else _bad_kind(msg)
            chunk = b""
            if kind is not None:
                if not in_bad:
                    self._count(kind)
                in_bad = True
            if msg is None:
                break
            if kind is None:
                in_bad = False
                self.good += 1
                yield msg
        if mav.buf_len() > 0:  # the datagram ended inside a packet
            if not in_bad:
                self._count(checks.TRUNCATED)
            self._drop_rest()

    def _count(self, kind: str) -> None:
        self.errors += 1
        self.by_kind[kind] = self.by_kind.get(kind, 0) + 1

    def _drop_rest(self) -> None:
        mav = self.mav
        mav.buf = bytearray()
        mav.buf_index = 0
        mav.expected_length = mavlink.HEADER_LEN_V1 + 2


def _bad_kind(msg) -> str | None:
    """None for a usable message, else the kind of bad packet it is."""
    if isinstance(msg, mavlink.MAVLink_bad_data):
        return checks.kind_of(str(msg.reason))
    if isinstance(msg, mavlink.MAVLink_unknown):
        return checks.UNKNOWN_ID
    shortest, longest = payload_lengths(type(msg))
    longest += wire.NEWER_EXTENSION_BYTES.get(msg.get_msgId(), 0)   # extensions newer than pymavlink's dialect
    length = msg.get_header().mlen
    if length > longest or length < (shortest if msg.get_msgbuf()[0] == V1_MAGIC else 1):
        return checks.BAD_LENGTH
    return None


@functools.lru_cache(maxsize=None)
def payload_lengths(msgtype) -> tuple[int, int]:
    """(bytes of the fields before the extensions, bytes of all fields) of a pymavlink message class.
    A MAVLink 1 payload holds at least the first; a MAVLink 2 payload (trailing zeros cut) at least
    one byte; none more than the second."""
    params = list(inspect.signature(msgtype.__init__).parameters.values())[1:]
    n_base = sum(1 for p in params if p.default is inspect.Parameter.empty)   # extensions have defaults
    fmt = msgtype.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    fields = re.findall(r"(\d*)([a-zA-Z?])", fmt.lstrip("<"))    # one per field, in wire order
    return sum(struct.calcsize("<" + n + c) for n, c in fields[:n_base]), msgtype.unpacker.size
