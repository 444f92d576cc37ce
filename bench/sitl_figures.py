"""Figures of ``tiltsitl serve`` (the MAVLink SITL), measured from a client on loopback UDP.

- Highest sustained ``--speed``: a fresh server per speed on a ladder (then bisected); sustained
  when, over the measuring window, the vehicle's clock (LOCAL_POSITION_NED.time_boot_ms) advances
  at >= SUSTAIN_FRACTION x speed against the wall clock and LOCAL_POSITION_NED still arrives at
  >= SUSTAIN_FRACTION x 50 Hz of vehicle time (the default telemetry: every fast stream at 50 Hz,
  DEBUG_VECTs included, about 18 messages per 20 ms of vehicle time).
- Setpoints absorbed: at --speed 1, armed in OFFBOARD, SET_POSITION_TARGET_LOCAL_NED offered at a
  ladder of rates; absorbed when the server counts >= (1 - MAX_LOSS) of the packets sent (its own
  closing summary) and keeps its speed as above. The figure is the highest rate absorbed.
- Setpoint latency: at --speed 1 in OFFBOARD with POSITION_TARGET_LOCAL_NED echoed at 1 kHz
  (SET_MESSAGE_INTERVAL 1000 us), a new target is sent at a random phase and the first echo that
  carries it is awaited. The echo's time_boot_ms is the start of the control step that tracked it.
  The wall time of sending is put on the vehicle's clock by the pacing anchor, estimated as the
  minimum over the preceding telemetry of (arrival wall time - time_boot / speed) (a message leaves
  right after its step ran, which is when that step was due). Latency = echo time - send time on that
  clock, in control periods; the estimate errs high by the send delay (~0.1 ms) and time_boot_ms is
  whole milliseconds (+-0.5 period at 1 kHz).
"""

from __future__ import annotations

import math
import os
import random
import statistics
import time

from pymavlink.dialects.v20 import common as mavlink

from bench.report import AT_LEAST, AT_MOST, Measurement
from bench.sitl_client import (
    LOCAL_POSITION_NED,
    POSITION_TARGET_LOCAL_NED,
    Link,
    connect,
    frames,
    serve,
    start_offboard,
    target_x,
    time_boot_ms,
)
from tiltsitl.base.params import lookup

TELEMETRY_HZ = 50.0
CONTROL_HZ = lookup("CTL_RATE_HZ").default
SUSTAIN_FRACTION = 0.95
MAX_LOSS = 0.01
WARMUP_WALL_S = 0.5
HEARTBEAT_WALL_S = 0.5
TARGET_SPEED = 100.0   # ArduPilot's autotest runs near 100x
TARGET_SETPOINTS_HZ = 2000.0
TARGET_LATENCY_PERIODS = 2.0
ECHO_INTERVAL_US = 1000
ECHO_TIMEOUT_S = 1.0     # a setpoint whose echo has not come by then is lost
BATCH_FLAG = "--batch-datagrams"   # several packets to a datagram (the default is PX4's one)


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of a process so far, from /proc/PID/stat (fields 14 and 15, in ticks)."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rpartition(")")[2].split()  # after the command name, which may hold blanks
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _clock_samples(samples: list, data: bytes, wall: float, ids=(LOCAL_POSITION_NED,)) -> None:
    """Append (wall, time_boot_ms) of every frame of the given ids in a datagram."""
    for msgid, payload in frames(data):
        if msgid in ids:
            samples.append((wall, time_boot_ms(payload)))


def _speed_and_rate(samples: list[tuple[float, int]]) -> tuple[float, float]:
    """(vehicle s per wall s, LOCAL_POSITION_NED per vehicle s) over (wall, time_boot_ms) samples."""
    if len(samples) < 2:
        return 0.0, 0.0
    (w0, t0), (w1, t1) = samples[0], samples[-1]
    sim_s = (t1 - t0) / 1e3
    return (sim_s / (w1 - w0) if w1 > w0 else 0.0), ((len(samples) - 1) / sim_s if sim_s > 0 else 0.0)


def _sustained(speed: float, achieved: float, telemetry_hz: float) -> bool:
    return achieved >= SUSTAIN_FRACTION * speed and telemetry_hz >= SUSTAIN_FRACTION * TELEMETRY_HZ


# --- speed ----------------------------------------------------------------------------------------

def speed_trial(speed: float, window_s: float, *extra: str) -> tuple[float, float, float, dict | None]:
    """(achieved speed, LOCAL_POSITION_NED rate in vehicle time, cores used, the server's own closing
    summary) of a server at ``speed`` (``extra``: more ``serve`` arguments, e.g. ``--batch-datagrams``);
    the cores are the server's CPU seconds (/proc) per wall second over the measuring window."""
    with serve(speed, *extra) as srv:
        link = Link(srv)
        if not connect(link):
            raise RuntimeError(f"tiltsitl {' '.join(srv.args)} did not answer")
        start, samples, beat, cpu = time.monotonic(), [], 0.0, None
        for wall, data in link.datagrams(WARMUP_WALL_S + window_s):
            if wall >= beat:
                link.heartbeat()
                beat = wall + HEARTBEAT_WALL_S
            if wall >= start + WARMUP_WALL_S:
                if cpu is None:
                    cpu = (wall, cpu_seconds(srv.proc.pid))
                _clock_samples(samples, data, wall)
        end = (time.monotonic(), cpu_seconds(srv.proc.pid))
        link.close()
    cores = (end[1] - cpu[1]) / (end[0] - cpu[0]) if cpu and end[0] > cpu[0] else 0.0
    return (*_speed_and_rate(samples), cores, srv.summary())


def highest_speed(ladder: list[float], window_s: float, bisections: int, *extra: str) -> tuple[float, list[dict]]:
    """The highest speed sustained: up the ladder to the first failure, then geometric bisection."""
    trials = []

    def ok(speed: float) -> bool:
        achieved, rate, cores, summary = speed_trial(speed, window_s, *extra)
        good = _sustained(speed, achieved, rate)
        trials.append({"speed": speed, "achieved": achieved, "telemetry_hz": rate, "cores": cores, "sustained": good,
                       "server": summary})
        return good

    best, worst = 0.0, None
    for s in ladder:
        if not ok(s):
            worst = s
            break
        best = s
    for _ in range(bisections if worst is not None and best > 0 else 0):
        mid = (best * worst) ** 0.5
        best, worst = (mid, worst) if ok(mid) else (best, mid)
    return best, trials


# --- setpoints absorbed ---------------------------------------------------------------------------

def setpoint_trial(rate_hz: float, window_s: float) -> dict:
    """Offer SET_POSITION_TARGET_LOCAL_NED at ``rate_hz`` (wall) to an OFFBOARD vehicle at speed 1."""
    with serve(1.0) as srv:
        link = Link(srv)
        if not connect(link):
            raise RuntimeError("tiltsitl serve did not answer")
        start_offboard(link)
        packets = [link.position_target(0.0, 0.0, -2.0).pack(link.mav) for _ in range(256)]  # seq 0..255
        samples, offered = [], 0
        t0 = time.monotonic()
        while (elapsed := time.monotonic() - t0) < window_s:
            due = int(elapsed * rate_hz)
            while offered < due:
                link.send_raw(packets[offered % len(packets)])
                offered += 1
            for wall, data in link.drain():
                _clock_samples(samples, data, wall)
            time.sleep(0.0002)
        time.sleep(0.2)  # let the last datagrams be read before the server stops
        sent = link.sent
        link.close()
    summary = srv.summary()
    received = summary["received_packets"] if summary else 0
    achieved, telemetry_hz = _speed_and_rate(samples)
    loss = 1.0 - received / sent
    return {"offered_hz": rate_hz, "sent": sent, "received": received, "sent_per_s": offered / window_s,
            "loss": loss, "achieved_speed": achieved, "telemetry_hz": telemetry_hz, "server": summary,
            "absorbed": loss <= MAX_LOSS and _sustained(1.0, achieved, telemetry_hz)}


def highest_setpoint_rate(ladder: list[float], window_s: float) -> tuple[float, list[dict]]:
    best, trials = 0.0, []
    for r in ladder:
        trial = setpoint_trial(r, window_s)
        trials.append(trial)
        if not trial["absorbed"]:
            break
        best = r
    return best, trials


# --- latency --------------------------------------------------------------------------------------

def latency_periods(samples: int, seed: int = 1) -> tuple[list[float], int]:
    """(control periods from sending a new position target to the first control step that tracked it,
    for each one whose echo came; how many of the ``samples`` setpoints never had an echo within
    ECHO_TIMEOUT_S, or went out while no telemetry came to put them on the vehicle's clock). Losses
    are failures, reported beside the figure: leaving them out would make a lossy server look fast."""
    rng = random.Random(seed)
    out, lost = [], 0
    with serve(1.0) as srv:
        link = Link(srv)
        if not connect(link):
            raise RuntimeError("tiltsitl serve did not answer")
        interval = link.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, POSITION_TARGET_LOCAL_NED, ECHO_INTERVAL_US)
        if link.ack(interval) != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError("the SITL refused SET_MESSAGE_INTERVAL for POSITION_TARGET_LOCAL_NED")
        start_offboard(link)
        for k in range(1, samples + 1):
            clock = []
            for wall, data in link.datagrams(0.03 + 0.02 * rng.random()):
                _clock_samples(clock, data, wall, ids=(LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED))
            if not clock:
                lost += 1
                continue
            anchor_wall_s = min(w - tb / 1e3 for w, tb in clock)
            x = round(0.01 * k, 2)
            sent_wall = time.monotonic()
            link.send(link.position_target(x))
            echo_ms = _first_echo(link, x, timeout_s=ECHO_TIMEOUT_S)
            if echo_ms is None:
                lost += 1
            else:
                sent_vehicle_ms = (sent_wall - anchor_wall_s) * 1e3
                out.append((echo_ms - sent_vehicle_ms) * CONTROL_HZ / 1e3)
        link.close()
    return out, lost


def _first_echo(link: Link, x: float, timeout_s: float) -> int | None:
    for _, data in link.datagrams(timeout_s):
        for msgid, payload in frames(data):
            if msgid == POSITION_TARGET_LOCAL_NED and abs(target_x(payload) - x) < 1e-5:
                return time_boot_ms(payload)
    return None


# --- all of it ----------------------------------------------------------------------------------------

def all_figures(quick: bool) -> list[Measurement]:
    """Every serve figure. Each rung of a ladder is one trial (a fresh server each), so the maximum speed
    and the setpoint rate are the highest rung passed, not medians; the trials are kept with the figure."""
    if quick:   # x1 and 100/s first: a rung that any machine passes, so the ladders are exercised
        speed_ladder, speed_window, bisections = [1, TARGET_SPEED], 0.5, 0
        rate_ladder, rate_window, latency_n = [100, TARGET_SETPOINTS_HZ], 0.5, 10
    else:
        speed_ladder, speed_window, bisections = [1, 2, 5, 10, 20, 40, 80, 160, 320], 3.0, 3
        rate_ladder, rate_window, latency_n = [500, 1000, 2000, 4000, 8000, 16000, 32000], 3.0, 200
    speed, speed_trials = highest_speed(speed_ladder, speed_window, bisections)
    # PX4's wire (one packet per datagram, the default) beside the opt-in batching it replaced
    batched, batched_trials = (None, []) if quick else highest_speed(speed_ladder, speed_window, bisections,
                                                                     BATCH_FLAG)
    # the ladder's first rung is x1 over the same window: the x1 figures are that trial's, not a second server's
    x1_trial = speed_trials[0]
    x1_speed, x1_cores = x1_trial["achieved"], x1_trial["cores"]
    fastest = max((t for t in speed_trials if t["achieved"] > 0), key=lambda t: t["achieved"], default=None)
    cpu_per_sim_s = fastest["cores"] / fastest["achieved"] if fastest else None
    rate, rate_trials = highest_setpoint_rate(rate_ladder, rate_window)
    lat, lost = latency_periods(latency_n)
    # a lost setpoint counts as an infinite latency: it moves the median and the percentiles up, never down
    everything = sorted(lat + [math.inf] * lost)
    p95 = everything[min(len(everything) - 1, int(0.95 * len(everything)))] if everything else None
    worst = everything[-1] if everything else None
    speed_note = "; ".join(f"x{t['speed']:g}: x{t['achieved']:.2f}, {t['telemetry_hz']:.1f} Hz, {t['cores']:.2f} cores"
                           for t in speed_trials)
    rate_note = "; ".join(f"{t['offered_hz']:g}/s: loss {100 * t['loss']:.1f} %, x{t['achieved_speed']:.2f}"
                          for t in rate_trials)
    lost_note = f"{lost} of {latency_n} setpoints lost (no echo within {ECHO_TIMEOUT_S:g} s), counted as infinite"
    latency_trials = [{"setpoints": latency_n, "echoed": len(lat), "lost": lost}]
    return [
        Measurement("serve_max_speed", "serve: highest --speed sustained (50 Hz telemetry)", speed, "x",
                    [speed], TARGET_SPEED, AT_LEAST, "one trial per rung (asked: achieved, telemetry): " + speed_note,
                    speed_trials),
        *([] if quick else [Measurement(
            "serve_max_speed_batched", "serve --batch-datagrams: highest --speed sustained", batched, "x",
            [batched], None, AT_LEAST, "the same ladder, several packets to a datagram", batched_trials)]),
        Measurement("serve_cores_x1", "serve: cores used by one vehicle at x1 (CPU time from /proc)", x1_cores,
                    "cores", [x1_cores], None, AT_MOST, f"achieved x{x1_speed:.3f}", [x1_trial]),
        Measurement("serve_cpu_per_sim_s", "serve: CPU seconds per simulated second, fastest trial", cpu_per_sim_s,
                    "s/s", [], None, AT_MOST,
                    f"at x{fastest['achieved']:.1f} (asked x{fastest['speed']:g})" if fastest else "",
                    [fastest] if fastest else []),
        Measurement("serve_setpoints_per_s", "serve: SET_POSITION_TARGET_LOCAL_NED absorbed", rate, "msg/s",
                    [rate], TARGET_SETPOINTS_HZ, AT_LEAST, "one trial per rung, offered: " + rate_note, rate_trials),
        Measurement("serve_latency_median_periods", "serve: setpoint to first control step, median",
                    statistics.median(everything) if everything else None, "periods", lat, None, AT_MOST,
                    f"{latency_n} setpoints at x1, control {CONTROL_HZ:g} Hz; {lost_note}", latency_trials),
        Measurement("serve_latency_p95_periods", "serve: setpoint to first control step, 95th percentile",
                    p95, "periods", [], TARGET_LATENCY_PERIODS, AT_MOST,
                    f"time_boot_ms resolution: 1 period; {lost_note}", latency_trials),
        Measurement("serve_latency_max_periods", "serve: setpoint to first control step, max",
                    worst, "periods", [], TARGET_LATENCY_PERIODS, AT_MOST, lost_note, latency_trials),
        Measurement("serve_latency_lost", "serve: setpoints lost (no echo)", lost, "setpoints", [lost], 0,
                    AT_MOST, lost_note, latency_trials),
    ]
