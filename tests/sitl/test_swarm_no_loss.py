"""100 vehicles for 10 s of simulated time lose no telemetry frame on loopback: every vehicle's sequence
numbers on the shared GCS port run without a gap, and its LOCAL_POSITION_NED covers the 10 s at 50 Hz of
vehicle time (500 positions and about 8,000 frames a vehicle, 800,000 in all). The swarm runs at x1 (the
issue's target); on a loaded machine it runs slower and the test takes longer, bounded by WALL_DEADLINE_S;
the reader is a thread with a large buffer. The same count over a whole minute, with the cores it takes, is
``make bench``'s (``swarm_100_minute_lost``): a loss is a matter of the traffic's rate, which is the same in
every second of the run, and 10 s already cross the slowest of the server's streams (the 1 Hz ones) ten
times and every vehicle's one-byte sequence number thirty times."""

from __future__ import annotations

import socket
import threading
import time
from collections import defaultdict

import pytest
from sitl_support import Server

from bench.sitl_client import LOCAL_POSITION_NED, headed_frames, time_boot_ms
from tiltsitl.mavlink import ports

pytestmark = pytest.mark.slow(20)  # about 20 s on an idle machine: started early in a parallel run

COUNT = 100
SIM_S = 10.0
RATE_HZ = 50.0
WALL_DEADLINE_S = 900.0
SO_RCVBUFFORCE = 33          # Linux: beyond net.core.rmem_max where the process may (else SO_RCVBUF's cap)
RCVBUF_BYTES = 1 << 27


class SequenceReader(threading.Thread):
    """Every frame on the GCS port: per system id the gaps in its sequence numbers and the vehicle times
    of its LOCAL_POSITION_NED."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RCVBUF_BYTES)
        except PermissionError:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.1)
        self.stop = threading.Event()
        self.last_seq: dict[int, int] = {}
        self.lost = defaultdict(int)
        self.frames = defaultdict(int)
        self.clock = defaultdict(list)

    def run(self) -> None:
        while not self.stop.is_set():
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            for sysid, seq, msgid, payload in headed_frames(data):
                if sysid in self.last_seq:
                    self.lost[sysid] += (seq - self.last_seq[sysid] - 1) % 256
                self.last_seq[sysid] = seq
                self.frames[sysid] += 1
                if msgid == LOCAL_POSITION_NED:
                    self.clock[sysid].append(time_boot_ms(payload))

    def covered_s(self) -> float:
        """Vehicle time every one of the COUNT vehicles has been heard over."""
        if len(self.clock) < COUNT:
            return 0.0
        return min((c[-1] - c[0]) / 1e3 for c in list(self.clock.values()))


@pytest.mark.timeout(WALL_DEADLINE_S + 300)
def test_a_hundred_vehicles_for_ten_seconds_lose_no_telemetry_frame():
    off = ports.free_port_offset(COUNT)
    reader = SequenceReader(ports.GCS_PORT + off)
    reader.start()
    try:
        with Server("--count", str(COUNT), "--port-offset", str(off), start_timeout_s=120.0) as srv:
            deadline = time.monotonic() + WALL_DEADLINE_S
            while reader.covered_s() < SIM_S and time.monotonic() < deadline:
                time.sleep(0.5)
            assert srv.proc.poll() is None
        time.sleep(0.5)                          # the last datagrams read
    finally:
        reader.stop.set()
        reader.join(timeout=5.0)
        reader.sock.close()
    assert sorted(reader.clock) == list(range(1, COUNT + 1))
    assert reader.covered_s() >= SIM_S
    assert sum(reader.lost.values()) == 0, {s: n for s, n in reader.lost.items() if n}
    for sysid, times in reader.clock.items():
        span_s = (times[-1] - times[0]) / 1e3
        assert len(times) - 1 == pytest.approx(span_s * RATE_HZ, abs=1), sysid   # every 20 ms, none skipped
    assert min(reader.frames.values()) > SIM_S * RATE_HZ * 10        # ~16 messages per 20 ms, not just positions
