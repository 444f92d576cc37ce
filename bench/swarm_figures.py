"""Figures of ``tiltsitl serve --count N`` (a swarm in one process), measured from outside the process.

A trial starts the swarm on a free port range, listens where QGroundControl would (the shared GCS
port) with a minimal frame scanner, and over the measuring window takes, per vehicle, the
LOCAL_POSITION_NED rate in vehicle time and the vehicle clock (time_boot_ms) against the wall clock,
the frames lost (gaps in each vehicle's sequence numbers on that link), and the server's CPU time
(/proc/PID/stat) per wall second: "cores". Default telemetry (every fast stream at 50 Hz).
"""

from __future__ import annotations

import socket
import time
from collections import defaultdict

from pymavlink.dialects.v20 import common as mavlink

from bench.report import AT_LEAST, AT_MOST, Measurement
from bench.sitl_client import LOCAL_POSITION_NED, time_boot_ms
from bench.sitl_figures import SUSTAIN_FRACTION, TELEMETRY_HZ, cpu_seconds
from tiltsitl.launch import HOST, Sitl
from tiltsitl.mavlink import wire
from tiltsitl.sitl import swarm

TARGET_CORES_100 = 1.4
START_TIMEOUT_S = 120.0   # a swarm of 254 opens 509 sockets and builds 254 autopilots before it is ready
STOP_TIMEOUT_S = 20.0


def swarm_trial(count: int, speed: float, window_s: float, warmup_s: float = 1.0) -> dict:
    """One swarm of ``count`` at ``speed``, heard on its GCS port for ``warmup_s`` + ``window_s`` of wall time."""
    off = swarm.free_port_offset(count)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
    sock.bind((HOST, swarm.GCS_PORT + off))
    sock.settimeout(0.05)
    clock = defaultdict(list)      # sysid -> [(wall, time_boot_ms)] of LOCAL_POSITION_NED
    last_seq, lost, frames_in = {}, 0, 0
    srv = Sitl("--count", str(count), "--port-offset", str(off), "--speed", f"{speed:g}",
               start_timeout_s=START_TIMEOUT_S, stop_timeout_s=STOP_TIMEOUT_S)
    try:
        with srv:
            deadline, start, cpu0 = time.monotonic() + START_TIMEOUT_S, None, None
            while time.monotonic() < deadline:
                try:
                    data = sock.recv(65536)
                except socket.timeout:
                    continue
                wall = time.monotonic()
                if start is None:
                    start, deadline = wall, wall + warmup_s + window_s
                measuring = wall >= start + warmup_s
                if measuring and cpu0 is None:
                    cpu0 = (wall, cpu_seconds(srv.proc.pid))
                i = 0
                while i + wire.V2_HEADER_BYTES <= len(data):   # header fields of each frame
                    sysid, seq = data[i + 5], data[i + 4]
                    if measuring:
                        if sysid in last_seq:
                            lost += (seq - last_seq[sysid] - 1) % 256
                        frames_in += 1
                    last_seq[sysid] = seq
                    length, incompat = data[i + 1], data[i + 2]
                    msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
                    if measuring and msgid == LOCAL_POSITION_NED:
                        payload = data[i + wire.V2_HEADER_BYTES:i + wire.V2_HEADER_BYTES + length]
                        clock[sysid].append((wall, time_boot_ms(payload)))
                    i += (wire.V2_HEADER_BYTES + length + wire.CHECKSUM_BYTES
                          + (wire.SIGNATURE_BYTES if incompat & mavlink.MAVLINK_IFLAG_SIGNED else 0))
            cpu1 = (time.monotonic(), cpu_seconds(srv.proc.pid))
    finally:
        sock.close()
    speeds, rates = [], []
    for samples in clock.values():
        (w0, t0), (w1, t1) = samples[0], samples[-1]
        if w1 > w0 and t1 > t0:
            speeds.append((t1 - t0) / 1e3 / (w1 - w0))
            rates.append((len(samples) - 1) / ((t1 - t0) / 1e3))
    return {"count": count, "speed": speed, "vehicles_seen": len(clock),
            "achieved": min(speeds) if speeds else 0.0, "telemetry_hz": min(rates) if rates else 0.0,
            "cores": (cpu1[1] - cpu0[1]) / (cpu1[0] - cpu0[0]) if start and cpu0 else 0.0,
            "frames": frames_in, "lost": lost}


def all_figures(quick: bool) -> list[Measurement]:
    counts, window = ([1], 0.5) if quick else ([1, 10, 100, 254], 5.0)
    out = []
    for n in counts:
        t = swarm_trial(n, 1.0, window)
        note = (f"{t['vehicles_seen']} of {n} seen, slowest vehicle x{t['achieved']:.3f}, LOCAL_POSITION_NED "
                f"{t['telemetry_hz']:.1f} Hz, {t['frames']} frames, {t['lost']} lost")
        out += [Measurement(f"swarm_{n}_speed", f"serve --count {n}: speed factor at x1 (slowest vehicle)",
                            t["achieved"], "x", [t["achieved"]], 0.98, AT_LEAST, note, [t]),
                Measurement(f"swarm_{n}_cores", f"serve --count {n}: cores used at x1", t["cores"], "cores",
                            [t["cores"]], TARGET_CORES_100 if n == 100 else None, AT_MOST,
                            f"{t['cores'] / n:.4f} cores per vehicle", [t]),
                Measurement(f"swarm_{n}_telemetry_hz", f"serve --count {n}: LOCAL_POSITION_NED per vehicle",
                            t["telemetry_hz"], "Hz", [t["telemetry_hz"]], SUSTAIN_FRACTION * TELEMETRY_HZ, AT_LEAST,
                            note, [t])]
    return out
