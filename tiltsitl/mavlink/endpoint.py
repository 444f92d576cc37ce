"""MAVLink endpoints: URL parsing and one non-blocking UDP socket per endpoint.

* ``udpin:HOST:PORT`` listens on HOST:PORT and sends to every peer that has sent it a MAVLink packet
  (a GCS or MAVSDK configured with ``udpout``).
* ``udpout:HOST:PORT`` sends to HOST:PORT (a listening GCS: QGroundControl on 14550, MAVSDK's
  ``udpin://`` on 14540) and reads the replies on the same socket. The socket is connected, so the
  kernel reports when nobody listens there (ICMP port unreachable); the endpoint then goes quiet for
  UNREACHABLE_BACKOFF_S before it tries again, and the simulation builds no telemetry for it meanwhile.

Both spellings are accepted: pymavlink's ``udpin:HOST:PORT`` and MAVSDK's ``udpin://HOST:PORT``.
HOST defaults to 127.0.0.1: only this machine can reach the vehicle unless another host is named
(``exposure_warning`` says what that lays open without signing).
One MAVLink packet per datagram, as PX4 sends them (clients are written for that: MAVSDK releases
before its LibmavReceiver was fixed, which MavlinkDirect reads through, kept only the last ~280 bytes of
a datagram, one message, so a batched datagram lost all its packets but the last there). Batching several
packets to a datagram, never one above MAX_DATAGRAM_BYTES, is an opt-in (``Endpoint(url, batch=True)``,
``tiltsitl serve --batch-datagrams``): fewer system calls, for clients that parse a whole datagram.
"""

from __future__ import annotations

import errno
import ipaddress
import socket
import time
from dataclasses import dataclass

UDPIN, UDPOUT = "udpin", "udpout"
DEFAULT_HOST = "127.0.0.1"
MAX_DATAGRAM_BYTES = 1472           # an Ethernet MTU minus the IP and UDP headers
RECV_BYTES = 65535
UNREACHABLE_BACKOFF_S = 1.0
MAX_PEERS = 16                      # udpin: the longest silent peer is forgotten beyond this
_UNREACHABLE = (errno.ECONNREFUSED, errno.EHOSTUNREACH, errno.ENETUNREACH)


class EndpointError(ValueError):
    """A MAVLink URL that cannot be used; the text says what was expected."""


@dataclass(frozen=True)
class EndpointUrl:
    mode: str   # UDPIN or UDPOUT
    host: str
    port: int

    def __str__(self) -> str:
        return f"{self.mode}:{self.host}:{self.port}"


def parse_url(text: str) -> EndpointUrl:
    """'udpin:HOST:PORT', 'udpout:HOST:PORT' or the same with '://'; HOST may be empty (127.0.0.1)."""
    mode, sep, rest = text.strip().partition(":")
    expected = f"expected udpin:HOST:PORT or udpout:HOST:PORT (or udpin://HOST:PORT), got {text!r}"
    if not sep or mode.lower() not in (UDPIN, UDPOUT):
        raise EndpointError(expected)
    rest = rest[2:] if rest.startswith("//") else rest
    host, sep, port_text = rest.rpartition(":")
    if not sep or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise EndpointError(f"{expected}: the port must be a number 1..65535")
    host = host.strip("[]") or DEFAULT_HOST
    try:
        host = socket.gethostbyname(host)
    except OSError:
        raise EndpointError(f"{expected}: unknown host {host!r}") from None
    return EndpointUrl(mode.lower(), host, int(port_text))


def exposure_warning(url: EndpointUrl) -> str | None:
    """What an unsigned endpoint that reaches beyond this machine lays open; None for a loopback one."""
    if ipaddress.ip_address(url.host).is_loopback:
        return None
    if url.mode == UDPIN:
        return f"{url} listens beyond this machine unsigned: whoever reaches it can command the vehicle"
    return f"{url} talks to another machine unsigned: whatever comes back from there commands the vehicle"


class Endpoint:
    """One UDP socket. ``receive()`` -> [(datagram, peer)]; ``send(packets)`` to every peer, one packet
    per datagram (``batch``: as many as fit in MAX_DATAGRAM_BYTES)."""

    def __init__(self, url: EndpointUrl, batch: bool = False):
        self.url = url
        self.batch = batch
        self.sent_datagrams = 0
        self.send_errors = 0
        self._quiet_until = 0.0
        self.heard = False   # a peer has sent us something (udpout: replies come back)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setblocking(False)
            if url.mode == UDPIN:
                self._sock.bind((url.host, url.port))
                self.peers: list[tuple[str, int]] = []
            else:
                local = DEFAULT_HOST if ipaddress.ip_address(url.host).is_loopback else "0.0.0.0"
                self._sock.bind((local, 0))
                self._sock.connect((url.host, url.port))
                self.peers = [(url.host, url.port)]
        except OSError:
            self._sock.close()
            raise

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def describe(self) -> str:
        host, port = self.local_address
        if self.url.mode == UDPIN:
            return f"listening on {self.url} (replies to every peer that sends)"
        return f"sending to {self.url} (from {host}:{port}, replies read there)"

    @property
    def active(self) -> bool:
        """Someone may be listening: a peer is known and the last send was not refused lately."""
        return bool(self.peers) and time.monotonic() >= self._quiet_until

    def add_peer(self, peer: tuple[str, int]) -> None:
        """A peer that sent a MAVLink packet (udpin: replies go to it from now on). Beyond MAX_PEERS the
        one silent longest is forgotten, so a flood from many ports cannot push out a GCS that talks."""
        self._quiet_until = 0.0
        self.heard = True
        if self.url.mode != UDPIN:
            return
        if self.peers and self.peers[-1] == peer:
            return
        if peer in self.peers:
            self.peers.remove(peer)
        self.peers.append(peer)   # most recently heard last
        if len(self.peers) > MAX_PEERS:
            self.peers.pop(0)

    def receive(self, max_datagrams: int = 64) -> list[tuple[bytes, tuple[str, int]]]:
        got = []
        for _ in range(max_datagrams):
            try:
                data, peer = self._sock.recvfrom(RECV_BYTES)
            except BlockingIOError:
                break
            except OSError as e:
                self._failed(e)
                break
            got.append((data, peer[:2]))
        return got

    def send(self, packets: list[bytes]) -> None:
        if not packets or not self.active:
            return
        datagrams = batches(packets, MAX_DATAGRAM_BYTES) if self.batch else packets
        # the socket's methods looked up once: one packet per datagram makes a call of every packet
        send = self._sock.send if self.url.mode == UDPOUT else None
        sendto = self._sock.sendto
        for peer in self.peers:
            for datagram in datagrams:
                try:
                    if send is not None:
                        send(datagram)
                    else:
                        sendto(datagram, peer)
                    self.sent_datagrams += 1
                except OSError as e:
                    self._failed(e)
                    if not self.active:
                        return

    def _failed(self, e: OSError) -> None:
        """Count it; nobody listening (udpout) silences the endpoint for a while. A full socket
        buffer just drops the datagram, as UDP would."""
        self.send_errors += 1
        if e.errno in _UNREACHABLE:
            self._quiet_until = time.monotonic() + UNREACHABLE_BACKOFF_S

    def close(self) -> None:
        self._sock.close()


def batches(packets: list[bytes], limit: int) -> list[bytes]:
    """Concatenate packets in order into datagrams of at most ``limit`` bytes (a larger packet alone)."""
    out: list[bytes] = []
    current: list[bytes] = []
    size = 0
    for p in packets:
        if current and size + len(p) > limit:
            out.append(b"".join(current))
            current, size = [], 0
        current.append(p)
        size += len(p)
    if current:
        out.append(b"".join(current))
    return out
