"""The wire as PX4 speaks it: one MAVLink packet per UDP datagram (MAVSDK's MavlinkDirect parser keeps
only the last 280 bytes of a datagram), and several only when ``--batch-datagrams`` asks, read on a raw
UDP socket from the real ``tiltsitl serve``."""

import socket
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Server

from tiltsitl.mavlink.endpoint import MAX_DATAGRAM_BYTES

HEADER_BYTES, CHECKSUM_BYTES, SIGNATURE_BYTES = 10, 2, 13
LISTEN_S = 0.5     # wall seconds of telemetry read (x4: 2 s of the vehicle's, 1000+ packets)


def frames(datagram: bytes) -> list[bytes]:
    """The MAVLink 2 frames one after another in ``datagram``, cut by their own length bytes; an error
    if anything else is there (a byte that does not start a frame, a frame cut short)."""
    out, i = [], 0
    while i < len(datagram):
        assert datagram[i] == mavlink.PROTOCOL_MARKER_V2, f"byte {i} of a datagram starts no MAVLink 2 frame"
        signed = datagram[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED
        end = i + HEADER_BYTES + datagram[i + 1] + CHECKSUM_BYTES + (SIGNATURE_BYTES if signed else 0)
        assert end <= len(datagram), "a frame cut short by its datagram's end"
        out.append(datagram[i:end])
        i = end
    return out


def listener() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(0.1)
    return sock


def read_for(sock: socket.socket, seconds: float) -> list[bytes]:
    """The datagrams that arrive in ``seconds`` of wall time from the first one on."""
    got, deadline = [], None
    while deadline is None or time.monotonic() < deadline:
        try:
            got.append(sock.recv(65535))
        except socket.timeout:
            continue
        deadline = deadline or time.monotonic() + seconds
    return got


@pytest.mark.slow(7)   # seconds on an idle machine: make test-slow
@pytest.mark.timeout(60)
def test_every_datagram_holds_exactly_one_mavlink_packet_and_the_opt_in_batches_them():
    with listener() as one_sock, listener() as batch_sock:
        # both servers start together (a start is most of the test's time)
        with Server("--endpoint", f"udpout:127.0.0.1:{one_sock.getsockname()[1]}", "--speed", "4"), \
                Server("--endpoint", f"udpout:127.0.0.1:{batch_sock.getsockname()[1]}", "--speed", "4",
                       "--batch-datagrams"):
            one = read_for(one_sock, LISTEN_S)
            batched = read_for(batch_sock, LISTEN_S)
    assert len(one) > 500
    assert all(len(frames(d)) == 1 for d in one)
    parser = mavlink.MAVLink(None)
    assert all(len(parser.parse_buffer(d) or []) == 1 for d in one)   # and pymavlink reads it whole
    counts = [len(frames(d)) for d in batched]
    assert max(counts) >= 10 and sum(counts) / len(counts) > 3          # many a datagram
    assert all(len(d) <= MAX_DATAGRAM_BYTES for d in batched)          # never above an Ethernet MTU's payload
