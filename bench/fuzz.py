"""``make fuzz``: the SITL's MAVLink side under seeded, bounded hostile traffic (``bench.hostile``).

First the mutation fuzz in process (every packet through the parser and the autopilot of a ``Bench``
vehicle, the state checked after each batch), then both generators against the real ``tiltsitl
serve`` while it hovers. It prints the counts and exits non-zero on a failed check:

    python -m bench.fuzz [--seconds 90] [--seed 1]

The loop rate kept during the blast is a figure of this machine (reported, and a problem only here,
never in the test suite, which a loaded machine must not fail).
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from collections import Counter

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from bench.harness import Bench, Gcs
from bench.hostile import (FENCE_ARGS, MAGIC_V2, POSITION_NED, VEHICLE, Hover, Mutator, blast, malformed_mix, packet,
                           templates)
from tiltsitl.launch import Sitl, free_udp_port
from tiltsitl.mavlink import modes


def finite_targets(vehicle) -> str | None:
    """What is not finite in the vehicle's targets, or None."""
    p = vehicle.position_target
    if p is not None:
        values = list(p.vel_ned_m_s) + list(p.acc_ned_m_s2) + [p.yaw_rad, p.yaw_rate_rad_s]
        if p.pos_mode == 0:
            values += list(p.pos_ned_m)
        if not all(math.isfinite(v) for v in values):
            return f"position target {p}"
    a = vehicle.attitude_target
    if a is not None:
        if not all(math.isfinite(v) for v in list(a.quat) + list(a.omega_frd_rad_s)):
            return f"attitude target {a}"
        if abs(math.sqrt(sum(v * v for v in a.quat)) - 1.0) > 1e-6:
            return f"attitude target not unit {a}"
    return None


MAX_STATUSTEXTS_PER_S = 100   # STATUSTEXT packets per simulation second beyond this are a flood


def fuzz_in_process(seed: int, seconds: float) -> dict:
    """Mutations of every handled message type, and the malformed mix, through one Bench vehicle (armed,
    flying in OFFBOARD) for ``seconds`` of wall time: the state and the targets are checked after
    every batch. Returns the counts; ``problems`` lists what failed."""
    rng = random.Random(seed)
    lines: list[str] = []
    b = Bench()
    b.autopilot.console = lines.append
    mutator = Mutator(rng, templates(b.autopilot))
    mix: Counter = Counter()
    mix_pool = malformed_mix(rng, 5000)
    hold = mavlink.MAVLink_set_position_target_local_ned_message(0, VEHICLE, 1, 1, POSITION_NED,
                                                                 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0)
    b.send(hold)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, modes.MAIN_OFFBOARD)
    problems: list[str] = []
    sent = texts = 0
    max_dist = 0.0
    t_end = time.monotonic() + seconds
    peer = ("127.0.0.1", 1)
    while time.monotonic() < t_end and len(problems) < 20:
        for k in range(20):
            if k % 4 == 0:
                d = rng.choice(mix_pool)
                data = d.data
                mix[d.kind] += 1
            else:
                data = mutator.next()
            sent += 1
            for msg in b.channel.parse(data, peer):
                b.autopilot.handle(msg, b.channel)
        b.step(2)
        out_msgs = b.channel.take()
        texts += sum(1 for p in out_msgs if p[7] == mavlink.MAVLINK_MSG_ID_STATUSTEXT and p[0] == MAGIC_V2)
        if not np.isfinite(b.fleet.x).all():
            problems.append(f"state not finite at t = {b.fleet.t:.3f} s")
            break
        bad = finite_targets(b.vehicle)
        if bad:
            problems.append(bad)
        max_dist = max(max_dist, float(np.hypot(*b.pos_ned_m[:2])))
        if rng.random() < 0.002:   # back into the air now and then (mutations land, disarm, reset ...)
            b.autopilot.handle(b.channel.parse(packet(hold), peer)[0], b.channel)
            for command, p in ((mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1,)),
                               (mavlink.MAV_CMD_DO_SET_MODE, (1, modes.MAIN_OFFBOARD))):
                b.autopilot.handle(b.channel.parse(packet(mavlink.MAVLink_command_long_message(
                    VEHICLE, 1, command, 0, *(list(p) + [0.0] * (7 - len(p))))), peer)[0], b.channel)
    if texts > MAX_STATUSTEXTS_PER_S * b.fleet.t:
        problems.append(f"STATUSTEXT flood: {texts} in {b.fleet.t:.1f} s")
    if b.autopilot.handler_errors:
        problems.append(f"{b.autopilot.handler_errors} handler errors: " + " | ".join(
            line for line in lines if line.startswith("error handling"))[:2000])
    result = {"datagrams": sent, "sim_s": round(float(b.fleet.t), 3), "statustexts": texts,
              "mutated_by_type": dict(b_sorted(mutator.by_type)), "by_mutation": dict(b_sorted(mutator.by_mutation)),
              "mix_by_kind": dict(b_sorted(mix)), "good": b.channel.good_packets,
              "bad": b.channel.decode_errors, "bad_by_kind": b.channel.errors_by_kind,
              "rejected_setpoints": b.autopilot.rejected_setpoints, "handler_errors": b.autopilot.handler_errors,
              "texts_held": b.autopilot.texts_held, "max_horizontal_m": round(max_dist, 1), "problems": problems}
    return result


def b_sorted(counter: Counter) -> list:
    return sorted(counter.items(), key=lambda kv: -kv[1])


# --- against the real server ------------------------------------------------------------------------

def fuzz_server(seed: int, seconds: float, speed: float = 4.0, rate_hz: float = 1500.0) -> dict:
    """The real server hovering while the mix and then mutations of every handled type are sent at it
    for ``seconds`` (half each). Returns the counts and ``problems``."""
    rng = random.Random(seed)
    n_mix = int(rate_hz * seconds / 2)
    mix = malformed_mix(rng, n_mix)
    mutator = Mutator(rng, templates(Bench().autopilot))
    mutated = [mutator.next() for _ in range(n_mix)]
    gcs_port, fuzz_port = free_udp_port(), free_udp_port()
    gcs = Gcs(gcs_port)
    problems: list[str] = []
    srv = Sitl("--endpoint", f"udpout:127.0.0.1:{gcs_port}", "--endpoint", f"udpin:127.0.0.1:{fuzz_port}",
               "--speed", f"{speed:g}", *FENCE_ARGS).start()
    try:   # a server that dies is a finding to report, not an exception: its exit code is checked below
        gcs.connect()
        hover = Hover(gcs)
        hover.take_off()
        phases = {}
        for name, data in (("mix", [d.data for d in mix]), ("mutations", mutated)):
            w0, w1, sent = hover.alongside(lambda d=data: blast(d, fuzz_port, rate_hz), pump_s=0.1)
            hover.pump(1.5)
            phases[name] = (w0, w1, sent)
            if not srv.alive:
                problems.append(f"server died during the {name}: {srv.console()[-3000:]}")
                break
        alive = srv.alive
        if alive:
            gcs.mav.ping_send(1, 77, 0, 0)
            try:
                gcs.wait("PING", lambda m: m.seq == 77, timeout_s=5, each=hover)
            except AssertionError:
                problems.append("no PING answer after the fuzz")
    finally:
        rc = srv.stop()
        gcs.close()
    console = srv.console()
    if not alive:
        problems.append("the server process died")
    elif rc != 0 or srv.killed:
        problems.append(f"exit code {rc}" + (" (killed: no exit within its stop timeout)" if srv.killed else ""))
    result: dict = {"speed": speed, "rate_hz": rate_hz, "mix_by_kind": dict(Counter(d.kind for d in mix)),
                    "mix_bad_expected": sum(d.bad for d in mix), "mutations_by_type": dict(mutator.by_type),
                    "mutations_by_mutation": dict(mutator.by_mutation)}
    if "mix" in phases:
        w0, w1, sent = phases["mix"]
        result["mix_sent"] = sent
        result["mix_speed"] = hover.speed_between(w0, w1)
        result["mix_worst_error_m"] = hover.worst_error_m(w0, w1)
        errors_after_mix = [s.errors_comm for w, s in hover.status if w <= w1 + 1.5]
        result["errors_comm_after_mix"] = errors_after_mix[-1] if errors_after_mix else None
        if abs(result["mix_speed"] - speed) > 0.05 * speed:
            problems.append(f"loop rate not kept during the mix: x{result['mix_speed']:.2f}")
        if result["mix_worst_error_m"] > 0.03:
            problems.append(f"position not held during the mix: {result['mix_worst_error_m']:.3f} m off")
    if "mutations" in phases:
        w0, w1, sent = phases["mutations"]
        result["mutations_sent"] = sent
        result["mutations_speed"] = hover.speed_between(w0, w1)
    result["errors_comm_end"] = hover.status[-1][1].errors_comm if hover.status else None
    result["drop_rate_comm_max"] = max((s.drop_rate_comm for _, s in hover.status), default=None)
    result["statustexts"] = len(gcs.texts)
    result["console_summaries"] = [line.strip() for line in console.splitlines() if "link: " in line]
    result["console_tracebacks"] = console.count("error handling")
    if "Cannot keep up" in console:
        problems.append("the server reported it could not keep up")
    if result["console_tracebacks"]:
        problems.append("handler errors on the server console")
    result["problems"] = problems
    return result


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seconds", type=float, default=90.0, help="total wall time (default 90)")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--speed", type=float, default=4.0, help="the server's --speed")
    args = p.parse_args(argv)
    t0 = time.monotonic()
    print(f"fuzz: seed {args.seed}, {args.seconds:g} s; in process first", flush=True)
    a = fuzz_in_process(args.seed, args.seconds * 0.5)
    _show("in process (mutations of every handled type)", a)
    s = fuzz_server(args.seed, args.seconds * 0.4, speed=args.speed)
    _show("real server (mix, then mutations)", s)
    problems = a["problems"] + s["problems"]
    print(f"fuzz: {time.monotonic() - t0:.0f} s wall, " + ("OK" if not problems else f"{len(problems)} PROBLEMS"))
    for line in problems:
        print(f"  PROBLEM: {line}")
    return 1 if problems else 0


def _show(title: str, result: dict) -> None:
    print(f"== {title}")
    for k, v in result.items():
        if k != "problems":
            print(f"  {k}: {v}")
    sys.stdout.flush()


if __name__ == "__main__":
    sys.exit(main())
