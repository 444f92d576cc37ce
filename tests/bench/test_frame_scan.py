"""The bench's compiled frame scan against pymavlink's parser: the same frames, senders, clocks and gaps."""

from __future__ import annotations

import socket

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bench.frame_scan import Receiver, scan

LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED


def _packets():
    """Datagrams of two systems: several frames each, a truncated time (0 ms), a signed frame, a gap."""
    out, mavs = [], {s: mavlink.MAVLink(None, srcSystem=s, srcComponent=1) for s in (3, 200)}
    mavs[200].signing.secret_key = bytes(range(32))
    mavs[200].signing.sign_outgoing = True
    mavs[200].signing.link_id = 1
    for k in range(6):
        dgram = b""
        for s, mav in mavs.items():
            if s == 3 and k == 4:
                mav.seq += 2                     # two frames of system 3 never sent: a gap
            x = float(k > 0)   # the first: every field zero, the payload truncated to one byte
            dgram += mavlink.MAVLink_local_position_ned_message(1000 * k + s if k else 0, x, x, x, 0, 0, 0).pack(mav)
            mav.seq += 1
            dgram += mavlink.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav)
            mav.seq += 1
        out.append(dgram)
    return out


def test_the_scan_reads_what_pymavlink_parses():
    dgrams = _packets()
    parser = mavlink.MAVLink(None)
    parser.signing.allow_unsigned_callback = lambda *a: True
    want = [(m.get_srcSystem(), m.time_boot_ms) for d in dgrams for m in parser.parse_buffer(d) or []
            if m.get_msgId() == LPN]
    buf = np.frombuffer(b"".join(dgrams), dtype=np.uint8)
    ends = np.cumsum([len(d) for d in dgrams]).astype(np.int64)
    last = np.full((2, 256), -1, dtype=np.int64)
    out = (*(np.empty(64, dtype=np.int64) for _ in range(3)), np.empty(64))
    frames, lost, n = scan(buf, ends, np.array([0, 0, 0, 1, 1, 1]), last, LPN, 12, *out)
    assert frames == 24 and n == 12
    assert sorted(zip(out[1][:n].tolist(), out[2][:n].tolist())) == sorted(want)   # time 0 truncated to nothing too
    assert sorted(out[3][:n].tolist()) == [0.0] * 2 + [1.0] * 10    # z: 0 where the payload was cut, else 1 m
    assert want[0] == (3, 0) and lost == 2            # socket 1 starts its own count: only the gap is lost
    assert last[1, 3] >= 0 and last[1, 200] >= 0


def test_a_receiver_drains_sockets_into_one_scan():
    socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    try:
        for s in socks:
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        dgrams = _packets()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            for k, d in enumerate(dgrams):
                tx.sendto(d, socks[k % 2].getsockname())
        rx = Receiver(socks, LPN)
        frames = clocks = 0
        for _ in range(50):
            got = rx.drain(socks)
            frames, clocks = frames + got[0], clocks + len(got[4])
            assert len(got[5]) == len(got[4])
            if frames == 24:
                break
        assert frames == 24 and clocks == 12 and set(rx.peers) == {0, 1}
    finally:
        for s in socks:
            s.close()
