"""Figures of ``tiltsitl serve --count N`` (a swarm in one process), measured from outside the process.

A trial starts the swarm on a free port range, listens where QGroundControl would (the shared GCS
port) with a minimal frame scanner, and over the measuring window takes, per vehicle, the
LOCAL_POSITION_NED rate in vehicle time and the vehicle clock (time_boot_ms) against the wall clock,
the frames lost (gaps in each vehicle's sequence numbers on that link), and the server's CPU time
(/proc/PID/stat) per wall second: "cores". Default telemetry (every fast stream at 50 Hz).

Setpoint latency (``latency_trial``), on the vehicle's own clock: a few vehicles of the swarm, each
in OFFBOARD through its listening port with POSITION_TARGET_LOCAL_NED echoed every control period
(SET_MESSAGE_INTERVAL 1000 us, the single server's bench echo). For each sample the client drains
that vehicle's socket (the newest echo is that of the last step the vehicle has finished: its clock
is then at least that step's end, ``t_seen`` + 1 period), sends a new target at once, and waits for
the first echo carrying it: the start of the first control step that used it. Latency = that step's
start - (t_seen + 1 period), in control periods: an upper bound of the wait on the vehicle's clock,
which a loaded machine cannot make longer (a vehicle that is not run does not advance its clock). A
echo that reached the client's socket (kernel timestamp) before the target was sent counts as seen even
if the client read it later, so a held-up client cannot lengthen the figure. A target whose echo has
not come LOST_PERIODS after t_seen (vehicle time) is lost, a failure.
"""

from __future__ import annotations

import random
import select
import socket
import struct
import time
from collections import defaultdict

from pymavlink.dialects.v20 import common as mavlink

from bench.report import AT_LEAST, AT_MOST, Measurement
from bench.sitl_client import (
    LOCAL_POSITION_NED,
    POSITION_TARGET_LOCAL_NED,
    Link,
    connect,
    frames,
    headed_frames,
    start_offboard,
    target_x,
    time_boot_ms,
)
from bench.sitl_figures import (
    CONTROL_HZ,
    ECHO_INTERVAL_US,
    SUSTAIN_FRACTION,
    TARGET_LATENCY_PERIODS,
    TELEMETRY_HZ,
    cpu_seconds,
)
from tiltsitl.launch import HOST, Sitl
from tiltsitl.sitl import swarm

TARGET_CORES_100 = 1.4
START_TIMEOUT_S = 120.0   # a swarm of 254 opens 509 sockets and builds 254 autopilots before it is ready
STOP_TIMEOUT_S = 20.0
LOST_PERIODS = 200        # vehicle time after t_seen by which a target's echo must have come
SAMPLE_WALL_S = 30.0      # however slow the machine, a sample ends by then (lost, if not echoed)
SEND_NS = 100_000         # a send call held up longer than this leaves the arrival unclear: sample again
SO_TIMESTAMPNS = 35       # Linux (asm-generic): receive timestamps in ns; the socket module does not name it
TIMESPEC = struct.Struct("qq")
COMMAND_TIMEOUT_S = 30.0  # a swarm on a loaded machine answers slowly
# the measured vehicles are put into OFFBOARD one after the other, each through its own handshake: the
# first ones must not fail safe to HOLD meanwhile (the figure is the latency, not the failsafe)
OFFBOARD_LOSS_S = 60.0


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
                for sysid, seq, msgid, payload in headed_frames(data):
                    if measuring:
                        if sysid in last_seq:
                            lost += (seq - last_seq[sysid] - 1) % 256
                        frames_in += 1
                        if msgid == LOCAL_POSITION_NED:
                            clock[sysid].append((wall, time_boot_ms(payload)))
                    last_seq[sysid] = seq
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


def _stamped(link: Link, timeout_s: float = 0.0):
    """(datagram, kernel arrival time in ns of CLOCK_REALTIME) as they come, for at most ``timeout_s``
    (0: only what is waiting). On loopback the arrival is the vehicle's send, to the microsecond."""
    end = time.monotonic() + timeout_s
    while True:
        try:
            data, ancillary, _, _ = link.sock.recvmsg(65536, socket.CMSG_SPACE(TIMESPEC.size))
        except (BlockingIOError, ConnectionRefusedError):
            left = end - time.monotonic()
            if left <= 0:
                return
            select.select([link.sock], [], [], min(left, 0.01))
            continue
        stamp = next((TIMESPEC.unpack(d[:TIMESPEC.size]) for level, kind, d in ancillary
                      if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS), None)
        if stamp is None:
            raise RuntimeError("the kernel gave no receive timestamp (SO_TIMESTAMPNS)")
        yield data, stamp[0] * 1_000_000_000 + stamp[1]


def _echoes(data: bytes):
    """(time_boot_ms, target x) of every POSITION_TARGET_LOCAL_NED in a datagram."""
    for msgid, payload in frames(data):
        if msgid == POSITION_TARGET_LOCAL_NED:
            yield time_boot_ms(payload), target_x(payload)


def latency_sample(link: Link, x: float) -> tuple[float | None, bool]:
    """One target x sent to the vehicle behind ``link`` (its echo streaming every control period):
    (control periods from the vehicle's clock at the target's arrival to the start of the first step that
    used it, an upper bound; or None: lost) and whether it is a measurement at all (False: sample again).

    The vehicle's clock at the arrival is at least t_seen + 1 period, t_seen the newest echo the vehicle
    had sent before the target left the client (its kernel timestamp earlier than the send): it sent that
    echo after finishing that step. Echoes that came in while the client was not looking count too, so
    a client held up anywhere (a loaded machine) does not lengthen the figure, nor does a vehicle that
    runs slowly or catches up (its clock is what is measured)."""
    seen_ms = None
    for data, _ in _stamped(link):
        for tb, _ in _echoes(data):
            seen_ms = tb if seen_ms is None else max(seen_ms, tb)
    before_ns = time.time_ns()
    link.send(link.position_target(x))
    after_ns = time.time_ns()
    lost_ms = None
    for data, stamp_ns in _stamped(link, SAMPLE_WALL_S):
        for tb, echoed_x in _echoes(data):
            if abs(echoed_x - x) < 1e-5:
                valid = seen_ms is not None and after_ns - before_ns <= SEND_NS
                return ((tb - seen_ms) * CONTROL_HZ / 1e3 - 1.0 if valid else None), valid
            if stamp_ns <= before_ns:
                seen_ms = tb if seen_ms is None else max(seen_ms, tb)
            if seen_ms is not None:
                lost_ms = seen_ms + LOST_PERIODS * 1e3 / CONTROL_HZ
            if lost_ms is not None and tb > lost_ms:
                return None, seen_ms is not None
    return None, seen_ms is not None


def latency_trial(count: int, vehicles: list[int], samples_each: int, speed: float = 1.0, seed: int = 1) -> dict:
    """Setpoint-to-control latency (control periods, vehicle clock) of the ``vehicles`` (0-based) of a swarm
    of ``count`` at ``speed``, ``samples_each`` targets each, sent at a random phase, the vehicles in turn."""
    rng = random.Random(seed)
    off = swarm.free_port_offset(count)
    links = {i: Link(port=swarm.listen_port(i, off), system=1 + i) for i in vehicles}
    for link in links.values():
        link.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    latencies, lost, retaken = defaultdict(list), defaultdict(int), 0
    srv = Sitl("--count", str(count), "--port-offset", str(off), "--speed", f"{speed:g}",
               "--param", f"COM_OF_LOSS_T={OFFBOARD_LOSS_S:g}",
               start_timeout_s=START_TIMEOUT_S, stop_timeout_s=STOP_TIMEOUT_S)
    try:
        with srv:
            for i, link in links.items():
                if not connect(link, START_TIMEOUT_S):
                    raise RuntimeError(f"vehicle {i} of tiltsitl {' '.join(srv.args)} did not answer")
                if link.ack(link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, POSITION_TARGET_LOCAL_NED,
                                         ECHO_INTERVAL_US), COMMAND_TIMEOUT_S) != mavlink.MAV_RESULT_ACCEPTED:
                    raise RuntimeError(f"vehicle {i} refused SET_MESSAGE_INTERVAL for POSITION_TARGET_LOCAL_NED")
                start_offboard(link, x_m=0.0, timeout_s=COMMAND_TIMEOUT_S)
            order = [i for _ in range(samples_each) for i in vehicles]
            k, sent = 0, 0
            while k < len(order):
                i = order[k]
                time.sleep(0.003 + 0.01 * rng.random())      # a random phase against the vehicle's steps
                sent += 1
                periods, valid = latency_sample(links[i], round(0.01 * sent, 2))   # each target its own x
                if not valid:
                    retaken += 1
                    continue
                if periods is None:
                    lost[i] += 1
                else:
                    latencies[i].append(periods)
                k += 1
    finally:
        for link in links.values():
            link.close()
    every = [v for i in vehicles for v in latencies[i]]
    n_lost = sum(lost.values())
    return {"count": count, "speed": speed, "vehicles": [1 + i for i in vehicles], "samples": every,
            "by_vehicle": {1 + i: latencies[i] for i in vehicles}, "lost": n_lost, "retaken": retaken,
            "max_periods": max(every) if every and not n_lost else None}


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
