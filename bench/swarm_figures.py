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

import contextlib
import math
import random
import select
import socket
import struct
import time
from collections import defaultdict

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bench.frame_scan import Receiver
from bench.report import AT_LEAST, AT_MOST, Measurement
from bench.sitl_client import (
    LOCAL_POSITION_NED,
    POSITION_TARGET_LOCAL_NED,
    Link,
    connect,
    frames,
    start_offboard,
    target_x,
    time_boot_ms,
)
from bench.sitl_figures import (
    BATCH_FLAG,
    CONTROL_HZ,
    ECHO_INTERVAL_US,
    SUSTAIN_FRACTION,
    TARGET_LATENCY_PERIODS,
    TELEMETRY_HZ,
    cpu_seconds,
)
from tiltsitl.launch import HOST, Sitl
from tiltsitl.mavlink import ports
from tiltsitl.sitl.protocol import streams

TARGET_CORES_100 = 1.4
LPN_Z_OFFSET = 12         # LOCAL_POSITION_NED: time_boot_ms, x, y, z (float32 each)
AIRBORNE_M = 1.0          # a vehicle higher than this at the end of the window is flying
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


def port_offsets(count: int, processes: int, rng=None) -> list[int]:
    """Port offsets for ``processes`` swarms of ``count`` each whose port ranges do not overlap."""
    span = ports.LISTEN_PORT - ports.OFFBOARD_PORT + count + 10
    offsets: list[int] = []
    while len(offsets) < processes:
        off = ports.free_port_offset(count, rng)
        if all(abs(off - o) > span for o in offsets):
            offsets.append(off)
    return offsets


def telemetry_requests(rate_hz: float, every_stream: bool) -> list[bytes]:
    """What a ground station sends once on a swarm's GCS port (target system 0: every vehicle) to have
    its telemetry at ``rate_hz``: every stream (REQUEST_DATA_STREAM of MAV_DATA_STREAM_ALL, as MAVProxy's
    ``set streamrate`` does; the 1 Hz status messages rise to that rate too), or only the streams that
    run faster by default (one SET_MESSAGE_INTERVAL each; the status messages stay at 1 Hz)."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
    if every_stream:
        return [mavlink.MAVLink_request_data_stream_message(0, 0, mavlink.MAV_DATA_STREAM_ALL, round(rate_hz),
                                                            1).pack(mav)]
    rates = streams.link_rates_hz(1.0)
    return [mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, streams.ID_OF[name],
                                                 1e6 / rate_hz, 0, 0, 0, 0, 0).pack(mav)
            for name in streams.NAMES if rates.get(name, 0.0) > rate_hz]


def takeoff_requests() -> list[bytes]:
    """Arm and take off (to MIS_TAKEOFF_ALT, then hold), sent to every vehicle at once (target system 0)."""
    mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
    nan = math.nan
    return [mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0,
                                                 0).pack(mav),
            mavlink.MAVLink_command_long_message(0, 0, mavlink.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, nan, nan, nan,
                                                 nan).pack(mav)]


def swarm_trial(count: int, speed: float, window_s: float, warmup_s: float = 1.0, processes: int = 1,
                telemetry_hz: float | None = None, every_stream: bool = True, flying: bool = False,
                extra: tuple[str, ...] = ()) -> dict:
    """``processes`` swarms of ``count`` each at ``speed`` (each on its own port range, as PX4 runs one
    process per vehicle), heard on their GCS ports for ``warmup_s`` + ``window_s`` of wall time once all
    have started. ``telemetry_hz``: the telemetry asked at that rate on each swarm's GCS port
    (``telemetry_requests``: every stream, or the fast ones only), the default rates otherwise; ``flying``:
    every vehicle armed and taken off (``takeoff_requests``; warmup_s must cover the climb); ``extra``: more
    ``serve`` arguments (``--batch-datagrams``). Speed and
    telemetry rate are the slowest vehicle's; cores: the processes' CPU seconds together per wall second."""
    offsets = port_offsets(count, processes)
    socks = []
    for off in offsets:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 24)
        sock.bind((HOST, ports.GCS_PORT + off))
        sock.setblocking(False)
        socks.append(sock)
    # a compiled scan (the listener must not take a core), which also reads LOCAL_POSITION_NED's z
    receiver = Receiver(socks, LOCAL_POSITION_NED, value_offset=LPN_Z_OFFSET)
    samples = []                   # per drain while measuring: (process, sysid, time_boot_ms, wall, z) arrays
    lost, frames_in = 0, 0
    requests = telemetry_requests(telemetry_hz, every_stream) if telemetry_hz is not None else []
    requests += takeoff_requests() if flying else []
    servers = [Sitl("--count", str(count), "--port-offset", str(off), "--speed", f"{speed:g}", *extra,
                    start_timeout_s=START_TIMEOUT_S * processes, stop_timeout_s=STOP_TIMEOUT_S) for off in offsets]
    try:
        with contextlib.ExitStack() as stack:
            for srv in servers:
                stack.enter_context(srv)
            pids = [srv.proc.pid for srv in servers]
            asked: set[int] = set()
            deadline, start, cpu0 = time.monotonic() + START_TIMEOUT_S * processes, None, None
            while time.monotonic() < deadline:
                ready, _, _ = select.select(socks, [], [], 0.05)
                wall = time.monotonic()
                if start is None and len(receiver.peers) == processes:
                    start, deadline = wall, wall + warmup_s + window_s
                measuring = start is not None and wall >= start + warmup_s
                if measuring and cpu0 is None:
                    cpu0 = (wall, sum(cpu_seconds(pid) for pid in pids))
                frames, gaps, source, sysid, boot_ms, z = receiver.drain(ready)
                for k, peer in receiver.peers.items():
                    if k not in asked:
                        for request in requests:
                            socks[k].sendto(request, peer)
                        asked.add(k)
                if measuring:
                    lost += gaps
                    frames_in += frames
                    samples.append((source, sysid, boot_ms, np.full(len(boot_ms), wall), z))
            cpu1 = (time.monotonic(), sum(cpu_seconds(pid) for pid in pids))
    finally:
        for sock in socks:
            sock.close()
    speeds, rates, airborne = [], [], 0
    if samples:
        source, sysid, boot_ms, walls, z = (np.concatenate(c) for c in zip(*samples))
        key = source * 256 + sysid
        senders = np.unique(key)
        for k in senders:
            mine = np.flatnonzero(key == k)          # in arrival order
            (w0, t0), (w1, t1) = (walls[mine[0]], boot_ms[mine[0]]), (walls[mine[-1]], boot_ms[mine[-1]])
            if w1 > w0 and t1 > t0:
                speeds.append((t1 - t0) / 1e3 / (w1 - w0))
                rates.append((len(mine) - 1) / ((t1 - t0) / 1e3))
            airborne += bool(z[mine[-1]] < -AIRBORNE_M)
    seen = len(senders) if samples else 0
    return {"count": count * processes, "processes": processes, "speed": speed, "vehicles_seen": seen, "flying": flying,
            "airborne": airborne,
            "achieved": min(speeds) if speeds else 0.0, "telemetry_hz": min(rates) if rates else 0.0,
            "asked_telemetry_hz": telemetry_hz or TELEMETRY_HZ,
            "cores": (cpu1[1] - cpu0[1]) / (cpu1[0] - cpu0[0]) if start and cpu0 else 0.0,
            "frames": frames_in, "lost": lost, "servers": [srv.summary() for srv in servers]}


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
    off = ports.free_port_offset(count)
    links = {i: Link(port=ports.listen_port(i, off), system=1 + i) for i in vehicles}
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


TARGET_SPEED = 0.98
FLEET_PROCESSES, FLEET_EACH, FLEET_TELEMETRY_HZ = 4, 250, 10.0   # N = 1000: four processes (system ids are one byte)
MINUTE_WINDOW_S = 60.0    # serve --count 100 heard for a whole minute (the suite's no-loss test: 10 s)
FLYING_WARMUP_S = 6.0     # the climb to MIS_TAKEOFF_ALT (2.5 m) and the hold settled before the window


def _trial_figures(key: str, label: str, t: dict) -> list[Measurement]:
    n = t["count"]
    asked = t["asked_telemetry_hz"]
    flying = f", {t['airborne']} airborne" if t.get("flying") else ""
    note = (f"{t['vehicles_seen']} of {n} seen{flying} ({t['processes']} process{'es' if t['processes'] > 1 else ''}), "
            f"slowest vehicle x{t['achieved']:.3f}, LOCAL_POSITION_NED {t['telemetry_hz']:.1f} Hz "
            f"(asked {asked:g}), {t['frames']} frames, {t['lost']} lost")
    return [Measurement(f"{key}_speed", f"{label}: speed factor at x1 (slowest vehicle)", t["achieved"], "x",
                        [t["achieved"]], TARGET_SPEED, AT_LEAST, note, [t]),
            Measurement(f"{key}_cores", f"{label}: cores used at x1", t["cores"], "cores", [t["cores"]],
                        TARGET_CORES_100 if n == 100 else None, AT_MOST, f"{t['cores'] / n:.4f} cores per vehicle", [t]),
            Measurement(f"{key}_telemetry_hz", f"{label}: LOCAL_POSITION_NED per vehicle", t["telemetry_hz"], "Hz",
                        [t["telemetry_hz"]], SUSTAIN_FRACTION * asked, AT_LEAST, note, [t]),
            Measurement(f"{key}_lost", f"{label}: telemetry frames lost (sequence numbers)", t["lost"], "frames",
                        [t["lost"]], 0, AT_MOST, note, [t])]


def all_figures(quick: bool) -> list[Measurement]:
    """Per swarm size: speed, cores, telemetry rate, frames lost; N = 1000 as FLEET_PROCESSES processes of
    FLEET_EACH at 10 Hz (the fast streams asked at 10 Hz; every stream at 10 Hz; the first with every vehicle
    flying); the setpoint latency at N = 100 (quick: small stand-ins, to exercise them; the every-stream ask
    left out)."""
    if quick:
        counts, window, fleet, latency = [1], 0.5, (2, 2), (2, [1], 3)
    else:
        counts, window, fleet, latency = [1, 10, 100, 254], 5.0, (FLEET_PROCESSES, FLEET_EACH), (100, [0, 33, 66, 99], 25)
    out = []
    for n in counts:
        out += _trial_figures(f"swarm_{n}", f"serve --count {n}", swarm_trial(n, 1.0, window))
    if not quick:   # a whole minute of N = 100 (the suite's no-loss test flies 10 s of it)
        out += _trial_figures("swarm_100_minute", "serve --count 100 for 60 s", swarm_trial(100, 1.0, MINUTE_WINDOW_S))
    if not quick:   # PX4's wire (one packet per datagram, the default) beside the opt-in batching, N = 100
        out += _trial_figures("swarm_100_batched", "serve --count 100 --batch-datagrams",
                              swarm_trial(100, 1.0, window, extra=(BATCH_FLAG,)))
    # a thousand vehicles send about 170,000 datagrams a second one packet each (PX4's wire, the default):
    # at about 10 us of kernel time a datagram that alone takes most of a core, so N = 1000 runs batched,
    # the documented way to carry it (docs/mavlink.md, Links)
    processes, each = fleet
    key, label = f"swarm_{processes * each}", f"{processes} x serve --count {each} {BATCH_FLAG}, 10 Hz"
    kinds = [("", "fast streams", {"every_stream": False}),
             ("_all", "every stream", {"every_stream": True}),
             ("_flying", "fast streams, all flying", {"every_stream": False, "flying": True})]
    for suffix, what, kwargs in (kinds[::2] if quick else kinds):
        t = swarm_trial(each, 1.0, window, warmup_s=FLYING_WARMUP_S if kwargs.get("flying") else 1.0,
                        processes=processes, telemetry_hz=FLEET_TELEMETRY_HZ, extra=(BATCH_FLAG,), **kwargs)
        out += _trial_figures(key + suffix, f"{label} ({what})", t)
    count, vehicles, samples_each = latency
    lat = latency_trial(count, vehicles, samples_each)
    note = (f"{len(lat['samples'])} setpoints to vehicles {lat['vehicles']} of {count} at x1, {lat['lost']} lost "
            f"(a loss is a failure: no max then), {lat['retaken']} sampled again; vehicle clock, control "
            f"{CONTROL_HZ:g} Hz")
    worst = lat["max_periods"] if lat["max_periods"] is not None else math.inf   # a loss: an infinite latency
    out += [Measurement(f"swarm_{count}_latency_max_periods", f"serve --count {count}: setpoint to control, max",
                        worst, "periods", lat["samples"], TARGET_LATENCY_PERIODS, AT_MOST, note, [lat]),
            Measurement(f"swarm_{count}_latency_lost", f"serve --count {count}: setpoints lost", lat["lost"],
                        "setpoints", [lat["lost"]], 0, AT_MOST, note, [lat])]
    return out
