"""``tilt-gcs replay`` into a listener on 127.0.0.1: every vehicle packet arrives, in order, never before
its time as recorded (at --speed), from the --start offset on."""

import dataclasses
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from sitl_support import free_udp_port

from gcs import replay
from tiltsitl import runner
from tiltsitl.base import airframe
from tiltsitl.mavlink import wire
from tiltsitl.mavlink.framing import Packer
from tiltsitl.reference import mission
from tiltsitl.telemetry import tlog

ROOT = Path(__file__).resolve().parents[2]
SPEED = 4.0
PACING_TOLERANCE_S = 0.1    # an unpaced replay is early by up to 0.5 s here, one at twice the speed by 0.25 s
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)   # Linux's value; Python names it from 3.12 on


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> Path:
    """A 2 s headless log of case d (its records stamped by simulation time) with a ground station's
    packet in it, which replay must leave out."""
    m = mission.load(ROOT / "mission" / "case_d.toml")
    run = dataclasses.replace(m.runs[0], duration_s=2.0)
    rows, _, _ = runner.simulate_run(run, airframe.load(m.airframe_path))
    path = tmp_path_factory.mktemp("replay") / "flight.tlog"
    tlog.write_headless(path, rows, start_time_us=1_700_000_000_000_000)
    with open(path, "ab") as f:  # a ground-station packet after the vehicle's
        f.write((1_700_000_001_000_000).to_bytes(8, "big") + Packer(255, 190).encode(wire.marker("x", 1)))
    return path


def _listen(port: int, until_quiet_s: float = 1.0, first_timeout_s: float = 20.0) -> list[tuple[float, bytes]]:
    """(arrival time, datagram) until nothing arrives for until_quiet_s. The arrival time is the kernel's
    (SO_TIMESTAMPNS): when this thread gets to read a datagram does not move it."""
    got = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        s.bind(("127.0.0.1", port))
        s.settimeout(first_timeout_s)
        try:
            while True:
                data, ancillary, _, _ = s.recvmsg(65535, socket.CMSG_SPACE(16))
                (stamp,) = [struct.unpack("qq", d[:16]) for level, kind, d in ancillary if kind == SO_TIMESTAMPNS]
                got.append((stamp[0] + stamp[1] * 1e-9, data))
                s.settimeout(until_quiet_s)
        except socket.timeout:
            pass
    return got


def _replay(path: Path, port: int, *args: str) -> tuple[list[tuple[float, bytes]], subprocess.CompletedProcess]:
    got: list = []
    listener = threading.Thread(target=lambda: got.extend(_listen(port)))
    listener.start()
    time.sleep(0.1)
    done = subprocess.run([sys.executable, "-m", "gcs.cli", "replay", str(path), "--to", f"udpout:127.0.0.1:{port}",
                           *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
    listener.join()
    return got, done


def test_replay_sends_every_vehicle_packet_in_order_paced_at_speed(recorded):
    records, _ = replay.read_records(recorded)
    vehicle = [r for r in records if r.system_id == 1]
    assert len(vehicle) < len(records)
    got, done = _replay(recorded, free_udp_port(), "--speed", f"{SPEED:g}")
    assert done.returncode == 0, done.stderr
    assert [d for _, d in got] == [r.packet for r in vehicle]          # all, in order, byte for byte
    arrival = np.array([t for t, _ in got]) - got[0][0]
    expected = (np.array([r.time_s for r in vehicle]) - vehicle[0].time_s) / SPEED
    assert expected[-1] == pytest.approx(2.0 / SPEED, abs=0.03)
    # paced: no packet comes before its time (after the first); late is what a loaded machine does, and how
    # late is a speed (the schedule and the waits are checked exactly against a fake clock in test_gcs_units)
    assert np.min(arrival - expected) > -PACING_TOLERANCE_S


def test_replay_from_a_start_offset(recorded):
    vehicle = [r for r in replay.read_records(recorded)[0] if r.system_id == 1]
    got, done = _replay(recorded, free_udp_port(), "--speed", "20", "--start", "1.5")
    assert done.returncode == 0, done.stderr
    later = [r.packet for r in vehicle if r.time_s >= vehicle[0].time_s + 1.5]
    assert 0 < len(later) < len(vehicle) and [d for _, d in got] == later
