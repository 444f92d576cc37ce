"""One link of the vehicle as it sees it (an endpoint, or the .tlog): its own sequence numbers (MAVLink
counts them per link, so a client that is sent a subset of the telemetry does not see false packet
loss), its own telemetry schedule, one parser per peer, and the packets waiting to go.
"""

from __future__ import annotations

from collections.abc import Iterator

from tiltsitl.mavlink.framing import Packer, Parser
from tiltsitl.sitl.protocol.streams import Schedule

MAX_PEER_PARSERS = 32   # parsers kept per channel; the longest silent peer's is dropped beyond this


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
        self._dropped = Parser()   # the totals of parsers dropped (peers long silent)
        self.signing = None        # a signing.Signing (``use_signing``), or None: nothing signed

    def use_signing(self, signing) -> None:
        """Sign every packet sent on this channel and parse only correctly signed ones (``signing.Signing``)."""
        self.signing = signing
        signing.attach(self.packer._mav)
        for parser in self._parsers.values():
            signing.attach(parser.mav)

    def send(self, msg) -> None:
        self.pending.append(self.packer.encode(msg))

    def take(self) -> list[bytes]:
        out, self.pending = self.pending, []
        return out

    def parse(self, data: bytes, peer) -> list:
        """The good messages of one datagram from ``peer``."""
        return list(self.messages(data, peer))

    def messages(self, data: bytes, peer) -> Iterator:
        """The good messages of one datagram from ``peer``, decoded as they are taken (``Parser.messages``)."""
        parser = self._parsers.pop(peer, None)
        if parser is None:
            parser = Parser()
            if self.signing is not None:
                self.signing.attach(parser.mav)
        self._parsers[peer] = parser  # most recently heard last
        if len(self._parsers) > MAX_PEER_PARSERS:
            old = self._parsers.pop(next(iter(self._parsers)))
            self._dropped.errors += old.errors
            self._dropped.good += old.good
            for kind, n in old.by_kind.items():
                self._dropped.by_kind[kind] = self._dropped.by_kind.get(kind, 0) + n
        return self._peer_messages(parser.messages(data), peer)

    def _peer_messages(self, messages: Iterator, peer) -> Iterator:
        # the signing check runs as each packet is decoded, maybe after another datagram's: tell it the sender
        if self.signing is not None:
            self.signing.peer = peer
        for msg in messages:
            yield msg
            if self.signing is not None:
                self.signing.peer = peer

    @property
    def decode_errors(self) -> int:
        """Bad packets received on this channel (SYS_STATUS errors_comm counts them)."""
        return self._dropped.errors + sum(p.errors for p in self._parsers.values())

    @property
    def good_packets(self) -> int:
        return self._dropped.good + sum(p.good for p in self._parsers.values())

    @property
    def errors_by_kind(self) -> dict[str, int]:
        out = dict(self._dropped.by_kind)
        for p in self._parsers.values():
            for kind, n in p.by_kind.items():
                out[kind] = out.get(kind, 0) + n
        return out
