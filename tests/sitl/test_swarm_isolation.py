"""What happens to one vehicle of a swarm stays with it: an offboard-loss failsafe (vehicle 2), bad
input on its port (vehicle 3) and a crash (vehicle 4, driven into the ground by a huge disturbance)
leave vehicles 1 and 5 in their mode, at their hold position and at their telemetry rates."""

from __future__ import annotations

import math
import socket
import statistics
import time
from collections import defaultdict

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink
from sitl_support import Listener, Server

from bench.sitl_client import Link, connect, start_offboard
from tiltsitl.mavlink import ports

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
N = 5
UNTOUCHED = (1, 5)               # system ids
FAILSAFE, BAD_INPUT, CRASH = 2, 3, 4
HOLD_TOLERANCE_M = 0.02          # a vehicle holding in still air moves far less than this
RATE_HZ = 50.0                   # LOCAL_POSITION_NED, vehicle time
WALL_DEADLINE_S = 180.0          # however slowly a loaded machine runs the swarm


class Record:
    """What the GCS port heard, per system id."""

    def __init__(self):
        self.lpn = defaultdict(list)        # (time_boot_ms, x, y, z)
        self.modes = defaultdict(list)      # HEARTBEAT custom_mode
        self.seqs = defaultdict(list)
        self.texts = defaultdict(list)
        self.errors = {}

    def add(self, messages: list) -> None:
        for m in messages:
            s, kind = m.get_srcSystem(), m.get_type()
            self.seqs[s].append(m.get_seq())
            if kind == "LOCAL_POSITION_NED":
                self.lpn[s].append((m.time_boot_ms, m.x, m.y, m.z))
            elif kind == "HEARTBEAT":
                self.modes[s].append(m.custom_mode)
            elif kind == "STATUSTEXT":
                self.texts[s].append(m.text)
            elif kind == "SYS_STATUS":
                self.errors[s] = m.errors_comm

    def span_s(self, s: int) -> float:
        t = self.lpn[s]
        return (t[-1][0] - t[0][0]) / 1e3 if len(t) > 1 else 0.0

    def rate_hz(self, s: int) -> float:
        return (len(self.lpn[s]) - 1) / self.span_s(s)


def _command(link: Link, command: int, *params: float) -> int | None:
    return link.ack(link.command(command, *params), timeout_s=30.0)


@pytest.mark.slow(11)   # seconds on an idle machine: make test-slow
@pytest.mark.timeout(600)
def test_a_failsafe_bad_input_and_a_crash_leave_the_other_vehicles_as_they_were():
    off = ports.free_port_offset(N)
    gcs = Listener(ports.GCS_PORT + off)
    crash = CRASH - 1
    # vehicle 4 carries a constant downward force, switched on later by its scale (1000 N x 100: ~4000 g)
    disturbance = ["--param", f"{crash}:SIM_DIST_TYPE=2", "--param", f"{crash}:SIM_DIST_FZ=1000",
                   "--param", f"{crash}:SIM_DIST_SCALE=0"]
    links = {s: Link(port=ports.listen_port(s - 1, off), system=s) for s in range(1, N + 1)}
    try:
        with Server("--count", str(N), "--port-offset", str(off), *disturbance) as srv:
            offboard = links[FAILSAFE]
            for s in (*UNTOUCHED, CRASH):
                assert connect(links[s])
                assert _command(links[s], mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == ACCEPTED
                assert _command(links[s], mavlink.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7) == ACCEPTED
            assert connect(offboard)
            start_offboard(offboard, z_m=-2.0, timeout_s=30.0)
            streaming = True
            rec = Record()
            deadline = time.monotonic() + WALL_DEADLINE_S

            def listen(record: Record, seconds: float) -> None:
                end = time.monotonic() + seconds
                while time.monotonic() < end:
                    if streaming:                      # vehicle 2's offboard stream, until it stops
                        offboard.send(offboard.position_target(0.0, 0.0, -2.0))
                    record.add(gcs.collect(0.02))

            # every vehicle of the three taken off holds at its altitude, vehicle 2 in OFFBOARD
            while time.monotonic() < deadline and not all(
                    any("Takeoff complete" in t for t in rec.texts[s]) for s in (*UNTOUCHED, CRASH)):
                listen(rec, 0.5)
            listen(Record(), 1.0)                      # settle (what is on its way)
            before = Record()
            while time.monotonic() < deadline and min(before.span_s(s) for s in UNTOUCHED) < 2.0:
                listen(before, 0.5)

            # the events: vehicle 2's stream stops, vehicle 3 gets junk and NaN, vehicle 4 is crashed
            streaming = False
            mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=mavlink.MAV_COMP_ID_MISSIONPLANNER)
            nan_setpoint = mavlink.MAVLink_set_position_target_local_ned_message(
                0, BAD_INPUT, 1, mavlink.MAV_FRAME_LOCAL_NED, 0, math.nan, 0, -1, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as junk:
                for k in range(50):
                    port = ports.listen_port(BAD_INPUT - 1, off)
                    junk.sendto(bytes([0xFD, 40, 0, 0, k]) + b"\x01" * 30, ("127.0.0.1", port))
                    junk.sendto(nan_setpoint, ("127.0.0.1", port))
                    junk.sendto(bytes(range(256)) * 4, ("127.0.0.1", port))
            links[CRASH].send(mavlink.MAVLink_param_set_message(CRASH, 1, b"SIM_DIST_SCALE", 100.0,
                                                                 mavlink.MAV_PARAM_TYPE_REAL32))
            after = Record()

            def crashed() -> bool:   # its last ten positions on the ground (or no longer numbers)
                z = [p[3] for p in after.lpn[CRASH][-10:]]
                return len(z) == 10 and not any(v < -0.3 for v in z)

            while time.monotonic() < deadline and not (
                    any("Failsafe" in t for t in after.texts[FAILSAFE]) and crashed()
                    and after.errors.get(BAD_INPUT, 0) > 0 and min(after.span_s(s) for s in UNTOUCHED) >= 3.0):
                listen(after, 0.5)
            assert srv.proc.poll() is None                               # the simulator flies on

        # the three events happened ...
        assert any("Failsafe" in t for t in after.texts[FAILSAFE]), after.texts[FAILSAFE]
        assert crashed(), after.lpn[CRASH][-10:]
        assert after.errors[BAD_INPUT] > 0 and any("rejected" in t for t in after.texts[BAD_INPUT])
        # ... and vehicles 1 and 5 saw none of them
        for s in UNTOUCHED:
            assert set(after.modes[s]) == set(before.modes[s]) and len(set(before.modes[s])) == 1, s
            hold = np.array([p[1:] for p in before.lpn[s]]).mean(axis=0)
            assert hold[2] < -2.0                                        # in the air (MIS_TAKEOFF_ALT 2.5 m)
            moved = np.abs(np.array([p[1:] for p in after.lpn[s]]) - hold).max()
            assert moved < HOLD_TOLERANCE_M, (s, moved)
            for rec_ in (before, after):
                assert rec_.rate_hz(s) == pytest.approx(RATE_HZ, rel=0.02), s
                gaps = [(b - a) % 256 for a, b in zip(rec_.seqs[s], rec_.seqs[s][1:])]
                assert set(gaps) == {1}, s                               # no frame lost on the GCS port
            assert after.errors[s] == 0
            assert not any(w in t for t in after.texts[s] for w in ("Failsafe", "rejected", "Collision")), \
                after.texts[s]
        assert statistics.mean(after.rate_hz(s) for s in UNTOUCHED) == pytest.approx(
            statistics.mean(before.rate_hz(s) for s in UNTOUCHED), rel=0.02)
    finally:
        gcs.sock.close()
        for link in links.values():
            link.close()
