"""MAVLink 2 framing for the SITL: packing with one packet sequence per link, tolerant parsing.

A ``Channel`` is one link as the vehicle sees it (an endpoint, or the .tlog): its own sequence
numbers (MAVLink counts them per link, so a client that is sent a subset of the telemetry does not
see false packet loss), its own telemetry schedule, one parser per peer, and the packets waiting to go.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import common as mavlink

from .streams import Schedule

MAX_PEER_PARSERS = 32   # parsers kept per channel; the longest silent peer's is dropped beyond this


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
    def system_id(self) -> int:
        return self._mav.srcSystem

    @system_id.setter
    def system_id(self, value: int) -> None:
        self._mav.srcSystem = int(value)


class Parser:
    """Bytes -> messages; a packet that fails its checksum or does not decode is counted, not raised."""

    def __init__(self):
        self._mav = mavlink.MAVLink(None)
        self._mav.robust_parsing = True
        self.errors = 0

    def parse(self, data: bytes) -> list:
        try:
            msgs = self._mav.parse_buffer(data) or []
        except Exception:  # noqa: BLE001 - pymavlink raises many kinds on hostile input
            self.errors += 1
            return []
        good = [m for m in msgs if not isinstance(m, (mavlink.MAVLink_bad_data, mavlink.MAVLink_unknown))]
        self.errors += sum(isinstance(m, mavlink.MAVLink_bad_data) for m in msgs)
        return good


class Channel:
    """One link of the vehicle: ``packer``, ``schedule`` of the telemetry it is sent, ``pending``
    packets not yet written, and per-peer parsers. ``active`` is false while nobody is there to
    hear it (the shell decides), and then no telemetry is built for it."""

    def __init__(self, name: str, rates_hz: dict[str, float], system_id: int):
        self.name = name
        self.packer = Packer(system_id)
        self.schedule = Schedule(rates_hz)
        self.pending: list[bytes] = []
        self.active = True
        self._parsers: dict[object, Parser] = {}
        self._dropped_errors = 0

    def send(self, msg) -> None:
        self.pending.append(self.packer.encode(msg))

    def take(self) -> list[bytes]:
        out, self.pending = self.pending, []
        return out

    def parse(self, data: bytes, peer) -> list:
        parser = self._parsers.pop(peer, None) or Parser()
        self._parsers[peer] = parser  # most recently heard last
        if len(self._parsers) > MAX_PEER_PARSERS:
            oldest = next(iter(self._parsers))
            self._dropped_errors += self._parsers.pop(oldest).errors
        return parser.parse(data)

    @property
    def decode_errors(self) -> int:
        return self._dropped_errors + sum(p.errors for p in self._parsers.values())
