"""MAVLink URLs and the UDP endpoints, on real loopback sockets."""

import socket
import time

import pytest
from sitl_support import free_udp_port

from tiltsitl.mavlink.endpoint import (
    MAX_DATAGRAM_BYTES,
    UDPIN,
    UDPOUT,
    Endpoint,
    EndpointError,
    EndpointUrl,
    batches,
    parse_url,
)


@pytest.mark.parametrize("text, expected", [
    ("udpin:127.0.0.1:14580", EndpointUrl(UDPIN, "127.0.0.1", 14580)),
    ("udpin://127.0.0.1:14540", EndpointUrl(UDPIN, "127.0.0.1", 14540)),
    ("udpout:localhost:14550", EndpointUrl(UDPOUT, "127.0.0.1", 14550)),
    ("UDPOUT://:14550", EndpointUrl(UDPOUT, "127.0.0.1", 14550)),
    ("udpin:0.0.0.0:14580", EndpointUrl(UDPIN, "0.0.0.0", 14580)),
])
def test_parse_url_accepts_pymavlink_and_mavsdk_spellings(text, expected):
    assert parse_url(text) == expected
    assert parse_url(str(expected)) == expected


@pytest.mark.parametrize("text", ["tcp:127.0.0.1:5760", "udpin:127.0.0.1", "udpin:127.0.0.1:0", "udpout:h:99999",
                                  "udpin:no-such-host.invalid:14550", "14550"])
def test_parse_url_rejects_with_what_was_expected(text):
    with pytest.raises(EndpointError, match="expected udpin:HOST:PORT"):
        parse_url(text)


def test_batches_keep_order_and_size():
    packets = [bytes([i]) * 500 for i in range(7)]
    out = batches(packets, MAX_DATAGRAM_BYTES)
    assert b"".join(out) == b"".join(packets)
    assert [len(d) for d in out] == [1000, 1000, 1000, 500]  # two 500-byte packets fit in 1472
    assert batches([b"x" * 3000], MAX_DATAGRAM_BYTES) == [b"x" * 3000]


def wait_receive(ep, timeout_s=2.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = ep.receive()
        if got:
            return got
        time.sleep(0.01)
    return []


@pytest.mark.parametrize("batch, expected", [(False, [b"a", b"b"]), (True, [b"ab"])])
def test_udpin_replies_to_every_peer_that_sent_one_packet_per_datagram_unless_batching(batch, expected):
    ep = Endpoint(parse_url(f"udpin:127.0.0.1:{free_udp_port()}"), batch)
    peers = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        assert not ep.active  # nobody to talk to yet
        for s in peers:
            s.bind(("127.0.0.1", 0))
            s.settimeout(2.0)
            s.sendto(b"hello", ep.local_address)
        got = []
        while len(got) < 2:
            more = wait_receive(ep)
            assert more
            got += more
        for _, peer in got:
            ep.add_peer(peer)
        assert ep.active
        ep.send([b"a", b"b"])
        for s in peers:   # as PX4: one packet per datagram; opted in, batched into one
            assert [s.recv(100) for _ in expected] == expected
    finally:
        ep.close()
        for s in peers:
            s.close()


def test_udpout_sends_reads_replies_and_goes_quiet_when_nobody_listens():
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 0))
    listener.settimeout(2.0)
    ep = Endpoint(parse_url(f"udpout:127.0.0.1:{listener.getsockname()[1]}"))
    try:
        assert ep.active
        ep.send([b"ping"])
        data, addr = listener.recvfrom(100)
        assert data == b"ping" and addr == ep.local_address
        listener.sendto(b"pong", addr)
        assert [d for d, _ in wait_receive(ep)] == [b"pong"]
        listener.close()
        for _ in range(3):  # the refusal (ICMP) is reported on the next send
            ep.send([b"anyone?"])
            time.sleep(0.02)
        assert not ep.active and ep.send_errors >= 1
    finally:
        ep.close()
        listener.close()


def test_a_taken_udpin_port_is_an_error():
    port = free_udp_port()
    first = Endpoint(parse_url(f"udpin:127.0.0.1:{port}"))
    try:
        with pytest.raises(OSError):
            Endpoint(parse_url(f"udpin:127.0.0.1:{port}"))
    finally:
        first.close()
