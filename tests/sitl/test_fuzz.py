"""A seeded, bounded fuzz of the real ``tiltsitl serve``: while a pymavlink GCS holds it hovering in
OFFBOARD, another socket on 127.0.0.1 blasts hostile traffic at it (``bench.hostile.malformed_mix``):
random bytes, truncated packets, bad CRCs, valid-CRC packets with wrong lengths, unknown ids, bad flags,
MAVLink 1 and 2 mixed, floods, and valid setpoints and commands that must be refused. The vehicle
keeps its position and its mode, counts every bad packet exactly once, and says so without flooding.

What is asserted holds on any machine: the mix is paced by the vehicle's own clock (so many datagrams
per simulated second, as the throttled STATUSTEXTs count them) and goes in step with the server (a PING
every SYNC_EVERY datagrams, answered before the next), so a loaded machine that runs the server slower
is sent less and loses nothing, and every bad packet is counted exactly; the loop rate kept under the
blast is a speed, measured by ``make fuzz``."""

import random
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port

from bench.hostile import FENCE_ARGS, Hover, blast, dense_flood, malformed_mix
from tiltsitl.mavlink import checks, modes
from tiltsitl.sitl.protocol import autopilot, health

SEED = 6
SPEED = 4.0
DATAGRAMS = 5000
MIX_PER_SIM_S = 312.5       # datagrams per simulated second: 16 s of simulation (4 s of wall clock at x4)
SYNC_EVERY = 25             # datagrams between two PINGs the mix waits for
OFFBOARD_LOSS_S = 5.0       # COM_OF_LOSS_T: 1.25 s of wall clock at x4 (the default 1 s is 0.25 s, which a loaded
                            # machine can leave this process unscheduled for; the failsafe itself is tested elsewhere)
HOLD_TOL_M = 0.03
FLOOD_DATAGRAMS, FLOOD_RATE_HZ = 2400, 1600.0   # 1.5 s of datagrams packed with valid packets: ~150k packets,
                                                # far more than the loop can handle (the kernel drops the rest)
COUNT_DEADLINE_S = 60.0     # wall seconds for SYS_STATUS to count everything (it stops waiting once it has)


@pytest.mark.slow(12)   # seconds on an idle machine: make test-slow
def test_a_hovering_vehicle_keeps_flying_through_a_seeded_blast_and_counts_it():
    mix = malformed_mix(random.Random(SEED), DATAGRAMS)
    expected_bad = sum(d.bad for d in mix)
    kinds = {d.kind for d in mix}
    assert len(kinds) == 10 and expected_bad > DATAGRAMS / 2
    gcs_port, fuzz_port = free_udp_port(), free_udp_port()
    gcs = Gcs(gcs_port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{gcs_port}", "--endpoint", f"udpin:127.0.0.1:{fuzz_port}",
                    "--speed", f"{SPEED:g}", "--param", f"COM_OF_LOSS_T={OFFBOARD_LOSS_S:g}", *FENCE_ARGS) as srv:
            gcs.connect()
            hover = Hover(gcs)
            hover.take_off(tol_m=0.01)
            hover.pump(1.0)
            before = hover.status[-1][1].errors_comm
            w0, w1, mix_sent = hover.alongside(lambda: blast([d.data for d in mix], fuzz_port, MIX_PER_SIM_S,
                                                             sync_every=SYNC_EVERY, clock=hover.vehicle_s))
            deadline = w1 + COUNT_DEADLINE_S
            while time.monotonic() < deadline and hover.status[-1][1].errors_comm < before + expected_bad:
                hover.pump(0.1)
            hover.pump(0.5)
            counted = hover.status[-1][1].errors_comm - before
            flood = dense_flood(random.Random(SEED), FLOOD_DATAGRAMS)
            f0, f1, flood_sent = hover.alongside(lambda: blast(flood, fuzz_port, FLOOD_RATE_HZ))
            hover.pump(0.5)
            assert srv.alive, srv.console()
            assert srv.stop() == 0, srv.console()
    finally:
        gcs.close()
    console = srv.console()
    assert (mix_sent, flood_sent) == (DATAGRAMS, FLOOD_DATAGRAMS)

    # the vehicle's clock went on through the mix and through the flood, in order, and the hover was kept
    assert hover.vehicle_s_between(w0, w1) >= (DATAGRAMS - 1) / MIX_PER_SIM_S - 0.1   # paced by it (20 ms telemetry)
    assert hover.vehicle_s_between(f0, f1) > 0.0
    stamps = [p[1] for p in hover.positions]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    assert hover.worst_error_m(w0, time.monotonic()) < HOLD_TOL_M
    last = hover.heartbeats[-1]
    assert last.custom_mode == modes.OFFBOARD and last.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED, console
    assert "error handling" not in console and "Failsafe" not in console

    # every bad packet counted once (in step with the server: none waited long enough to be dropped), and seen
    assert counted == expected_bad
    assert hover.status[-1][1].errors_comm - before == expected_bad   # the flood was all good packets
    assert max(s.drop_rate_comm for w, s in hover.status if w0 <= w <= w1) > 0

    # refusals said, naming the field, but throttled: one per message and field per SETPOINT_WARN_PERIOD_S,
    # within a burst limit of all texts per simulated second, so which fields are said first depends on when
    # each datagram came (every refusal's wording is tested one by one in test_bad_input); the console, which
    # a pipe carries whole, has them all, the GCS those its socket did not drop while this process waited
    said = {line.split("] ", 1)[1].split(" (+")[0] for line in console.splitlines() if " rejected: " in line}
    fields = {text.split(" rejected: ")[1].split(" ")[0] for text in said}
    assert {t.split(" ")[0] for t in said} == {"SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"}, said
    assert len(fields) >= 4 and fields <= {"x", "y", "z", "x,", "yaw", "vx", "yaw_rate", "q", "q[0]",
                                           "body_roll_rate", "body_pitch_rate", "target_system"}, said
    rejected = [t for t in gcs.texts if " rejected: " in t]
    assert rejected and {t.split(" (+")[0] for t in rejected} <= said   # the link told the same
    sim_s = hover.vehicle_s_between(w0, time.monotonic())
    assert len(rejected) <= (sim_s / autopilot.SETPOINT_WARN_PERIOD_S + 1) * 4
    assert len(gcs.texts) < 100, gcs.texts

    # the console: a summary at most once per SUMMARY_PERIOD_S of simulation time, with the kinds
    summaries = [line for line in console.splitlines() if "link: dropped" in line]
    assert 1 <= len(summaries) <= sim_s / health.SUMMARY_PERIOD_S + 1
    assert all(k in console for k in (checks.BAD_CRC, checks.TRUNCATED, checks.UNKNOWN_ID, checks.BAD_LENGTH))
