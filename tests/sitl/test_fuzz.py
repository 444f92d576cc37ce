"""A seeded, bounded fuzz of the real ``tiltsitl serve``: while a pymavlink GCS holds it hovering in
OFFBOARD, another socket on 127.0.0.1 blasts hostile traffic at it (``fuzz_sitl.malformed_mix``):
random bytes, truncated packets, bad CRCs, valid-CRC packets with wrong lengths, unknown ids, bad flags,
MAVLink 1 and 2 mixed, floods, and valid setpoints and commands that must be refused. The vehicle
keeps its loop rate, its position and its mode, counts what was bad, and says so without flooding."""

import random
import threading
import time

import pytest
from fuzz_sitl import Hover, blast, dense_flood, malformed_mix
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Gcs, Server, free_udp_port

from tiltsitl.mavlink import checks, modes
from tiltsitl.sitl.protocol import autopilot, health

SEED = 6
SPEED = 4.0
DATAGRAMS = 5000
RATE_HZ = 1250.0            # datagrams per wall second: 4 s of blast (16 s of simulation)
HOLD_TOL_M = 0.03
FLOOD_DATAGRAMS, FLOOD_RATE_HZ = 2400, 1600.0   # 1.5 s of datagrams packed with valid packets: ~150k packets,
                                                # far more than the loop can handle (the kernel drops the rest)
SETTLE_S = 3.0              # wall seconds for the last SYS_STATUS to count everything


def test_a_hovering_vehicle_keeps_flying_through_a_seeded_blast_and_counts_it():
    mix = malformed_mix(random.Random(SEED), DATAGRAMS)
    expected_bad = sum(d.bad for d in mix)
    kinds = {d.kind for d in mix}
    assert len(kinds) == 10 and expected_bad > DATAGRAMS / 2
    gcs_port, fuzz_port = free_udp_port(), free_udp_port()
    gcs = Gcs(gcs_port)
    try:
        with Server("--endpoint", f"udpout:127.0.0.1:{gcs_port}", "--endpoint", f"udpin:127.0.0.1:{fuzz_port}",
                    "--speed", f"{SPEED:g}") as srv:
            gcs.connect()
            hover = Hover(gcs)
            hover.take_off(tol_m=0.01)
            hover.pump(1.0)
            before = hover.status[-1][1].errors_comm
            sent = []
            sender = threading.Thread(target=lambda: sent.append(blast([d.data for d in mix], fuzz_port, RATE_HZ)))
            w0 = time.monotonic()
            sender.start()
            while sender.is_alive():
                hover.pump(0.05)
            w1 = time.monotonic()
            deadline = w1 + SETTLE_S
            while time.monotonic() < deadline and hover.status[-1][1].errors_comm < before + expected_bad:
                hover.pump(0.1)
            hover.pump(0.5)
            counted = hover.status[-1][1].errors_comm - before
            flood = dense_flood(random.Random(SEED), FLOOD_DATAGRAMS)
            sender = threading.Thread(target=lambda: sent.append(blast(flood, fuzz_port, FLOOD_RATE_HZ)))
            f0 = time.monotonic()
            sender.start()
            while sender.is_alive():
                hover.pump(0.05)
            f1 = time.monotonic()
            hover.pump(0.5)
            assert srv.proc.poll() is None, srv.console()
            assert srv.stop() == 0, srv.console()
    finally:
        gcs.close()
    console = srv.console()
    assert sent == [DATAGRAMS, FLOOD_DATAGRAMS]

    # the loop rate and the hover were kept, through the mix and through the flood
    assert hover.speed_between(w0, w1) == pytest.approx(SPEED, rel=0.05)
    assert hover.speed_between(f0, f1) == pytest.approx(SPEED, rel=0.05)
    assert hover.worst_error_m(w0, time.monotonic()) < HOLD_TOL_M
    last = hover.heartbeats[-1]
    assert last.custom_mode == modes.OFFBOARD and last.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert "Cannot keep up" not in console and "error handling" not in console and "Failsafe" not in console

    # every bad packet counted once (UDP on loopback drops nothing at this rate), and their share seen
    assert counted == expected_bad
    assert hover.status[-1][1].errors_comm - before == expected_bad   # the flood was all good packets
    assert max(s.drop_rate_comm for w, s in hover.status if w0 <= w <= w1) > 0

    # refusals said, naming the field, but throttled: at most a burst per SETPOINT_WARN_PERIOD_S of sim time
    rejected = [t for t in gcs.texts if " rejected: " in t]
    for field in ("x is NaN", "target_system 7 is not this vehicle", "rejected: q", "GF_MAX_HOR_DIST"):
        assert any(field in t for t in rejected), (field, rejected)
    sim_s = (w1 - w0) * SPEED + SETTLE_S * SPEED
    assert len(rejected) <= (sim_s / autopilot.SETPOINT_WARN_PERIOD_S + 1) * 4
    assert len(gcs.texts) < 100, gcs.texts

    # the console: a summary at most once per SUMMARY_PERIOD_S of simulation time, with the kinds
    summaries = [line for line in console.splitlines() if "link: dropped" in line]
    assert 1 <= len(summaries) <= sim_s / health.SUMMARY_PERIOD_S + 1
    assert all(k in console for k in (checks.BAD_CRC, checks.TRUNCATED, checks.UNKNOWN_ID, checks.BAD_LENGTH))
