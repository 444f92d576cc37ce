"""Helpers for the SITL tests: the vehicle's MAVLink side without sockets (``Bench``), the real
``tiltsitl serve`` process on free loopback ports (``Server``, the project's one launcher) with a
pymavlink ground station (``Gcs``), setpoint builders, MAVProxy as a process and UDP relays between a
vehicle and its client (``Relay``, ``LossyRelay``: a bad radio)."""

from __future__ import annotations

import asyncio
import math
import socket
import struct
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

# re-exported for the tests: the harness is shared with the fuzz driver, the launcher with the demo and the bench
from bench.harness import GCS_COMPONENT, GCS_SYSTEM, Bench, Gcs, joined_statustexts  # noqa: F401
from tiltsitl.base import geodesy
from tiltsitl.base.layout import OUT
from tiltsitl.launch import Sitl as Server  # noqa: F401
from tiltsitl.launch import free_udp_port  # noqa: F401
from tiltsitl.mavlink import modes
from tiltsitl.telemetry import messages as T

POSITION_YAW_MASK = 2552  # MAVSDK's set_position_ned: position and yaw valid
# ``[*SIGINT_IGNORED, ARGS...]`` runs ``python ARGS`` with SIGINT ignored, as a background job of a non-interactive
# shell (a script's `&`, a CI runner, `make test` started so) inherits it: an ignored disposition survives exec
SIGINT_IGNORED = (sys.executable, "-c", "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
                  "os.execv(sys.executable, [sys.executable, *sys.argv[1:]])")
VELOCITY_MASK = 2503      # MAVSDK's set_velocity_ned: velocity valid


def position_target(x: float = 0.0, y: float = 0.0, z: float = -2.0, yaw: float = 0.0, target: int = 1):
    """SET_POSITION_TARGET_LOCAL_NED to system ``target``: hold (x, y, z) NED with ``yaw``, as MAVSDK sends it."""
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, target, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_YAW_MASK, x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0)


def velocity_target(vx: float, vy: float, vz: float):
    """SET_POSITION_TARGET_LOCAL_NED with only the velocity valid (NED, m/s)."""
    nan = float("nan")
    return mavlink.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, mavlink.MAV_FRAME_LOCAL_NED, VELOCITY_MASK, nan, nan, nan, vx, vy, vz, 0, 0, 0, 0, 0)


def heartbeats_every(gcs, period_s: float):
    """An ``each`` callable for ``Gcs.wait``/``command``: a GCS HEARTBEAT every ``period_s`` wall seconds, the
    wall time of the latest in ``.last_s`` (a link-loss test stops calling it)."""

    def beat():
        if time.monotonic() - beat.last_s >= period_s:
            beat.last_s = time.monotonic()
            gcs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    beat.last_s = 0.0
    return beat


def offboard_hover(settle_s: float, z: float = -1.0, **params) -> Bench:
    """A Bench vehicle armed in OFFBOARD, streaming a hold at [0, 0, z] for ``settle_s`` simulated seconds."""
    b = Bench(**params)
    b.send(position_target(0.0, 0.0, z))
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     modes.MAIN_OFFBOARD)[0].result == mavlink.MAV_RESULT_ACCEPTED
    b.run(settle_s, each=lambda: b.send(position_target(0.0, 0.0, z)))
    return b


LOSSY_DROP, LOSSY_DUPLICATE, LOSSY_HOLD_BACK = 0.20, 0.05, 0.10


class Relay:
    """Vehicle <-> relay <-> clients on 127.0.0.1. The vehicle sends to ``vehicle_port``; the relay forwards
    each datagram to every one of ``client_ports`` (a port or several; each copy has its own fate) and sends
    what a client sends back to the vehicle's address. ``_relay`` decides each datagram's fate (here:
    forward it); subclasses drop, duplicate or hold some back."""

    def __init__(self, client_ports: int | tuple[int, ...]):
        ports = (client_ports,) if isinstance(client_ports, int) else tuple(client_ports)
        self.clients = [("127.0.0.1", p) for p in ports]
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.vehicle_port = self.sock.getsockname()[1]
        self.vehicle = None
        self.counts = {"in": 0, "sent": 0}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()

    def _run(self):
        while not self._stop.is_set():
            try:
                data, peer = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            if peer in self.clients:
                if self.vehicle is not None:
                    self._relay(data, self.vehicle)
                continue
            self.vehicle = peer
            for client in self.clients:
                self._relay(data, client)

    def _relay(self, data: bytes, dest) -> None:
        self.counts["in"] += 1
        self._send(data, dest)

    def _send(self, data: bytes, dest) -> None:
        self.counts["sent"] += 1
        self.sock.sendto(data, dest)


class LossyRelay(Relay):
    """A bad radio, both ways: drops LOSSY_DROP of the datagrams, duplicates LOSSY_DUPLICATE and holds
    LOSSY_HOLD_BACK back to send after the next one (reordering). Counts per fate."""

    def __init__(self, client_ports: int | tuple[int, ...], rng):
        super().__init__(client_ports)
        self.rng = rng
        self.counts = {"in": 0, "dropped": 0, "duplicated": 0, "reordered": 0, "sent": 0}
        self._held = {}   # per destination: a datagram to send after the next one

    def _relay(self, data: bytes, dest) -> None:
        c, r = self.counts, self.rng.random()
        c["in"] += 1
        if r < LOSSY_DROP:
            c["dropped"] += 1
            return
        if r < LOSSY_DROP + LOSSY_HOLD_BACK and dest not in self._held:
            c["reordered"] += 1
            self._held[dest] = data
            return
        copies = 2 if self.rng.random() < LOSSY_DUPLICATE else 1
        c["duplicated"] += copies - 1
        for _ in range(copies):
            self._send(data, dest)
        held = self._held.pop(dest, None)
        if held is not None:
            self._send(held, dest)


class MavProxy:
    """``mavproxy.py --master udpin:...`` with stdin and stdout piped."""

    def __init__(self, port: int):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", "--no-state"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.output: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.proc.stdout:
            self.output.append(line)

    def text(self) -> str:
        return "".join(self.output)

    def send(self, line: str) -> None:
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()

    def expect(self, fragment: str, timeout_s: float = 15.0, after: int = 0) -> int:
        """Wait until ``fragment`` appears in the output (past character ``after``); its position."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            i = self.text().find(fragment, after)
            if i >= 0:
                return i + len(fragment)
            time.sleep(0.05)
        raise AssertionError(f"MAVProxy never said {fragment!r}:\n{self.text()}")

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.send("exit")
                self.proc.wait(timeout=5)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()


def one_row_messages(name: str, row, home, motor_max_rad_s: float, armed=True, custom_mode=modes.OFFBOARD,
                     system_status=mavlink.MAV_STATE_ACTIVE) -> list:
    """The pymavlink messages of stream ``name`` for one OUT row, built one by one (the reference the
    vectorised encoders are compared with)."""
    ms, us = round(row[OUT.time_s] * 1e3), round(row[OUT.time_s] * 1e6)
    return {
        "HEARTBEAT": lambda: [T.heartbeat(armed, custom_mode, system_status)],
        "HOME_POSITION": lambda: [T.home_position(home, us)],
        "LOCAL_POSITION_NED": lambda: [T.local_position_ned(row, ms)],
        "GLOBAL_POSITION_INT": lambda: [T.global_position_int(row, ms, home)],
        "ATTITUDE": lambda: [T.attitude(row, ms)],
        "ATTITUDE_QUATERNION": lambda: [T.attitude_quaternion(row, ms)],
        "POSITION_TARGET_LOCAL_NED": lambda: [T.position_target_local_ned(row, ms)],
        "ATTITUDE_TARGET": lambda: [T.attitude_target(row, ms)],
        "HIGHRES_IMU": lambda: [T.highres_imu(row, us)],
        "ACTUATOR_OUTPUT_STATUS": lambda: [T.actuator_output_status(row, us)],
        "SERVO_OUTPUT_RAW": lambda: [T.servo_output_raw(row, us, motor_max_rad_s)],
        "DEBUG_VECT": lambda: T.debug_vects(row, us),
        "HIL_STATE_QUATERNION": lambda: [T.hil_state_quaternion(row, us, home)],
        "GPS_RAW_INT": lambda: [T.gps_raw_int(row, us, home)],
        "SCALED_IMU": lambda: [T.scaled_imu(row, ms)],
        "VFR_HUD": lambda: [T.vfr_hud(row, home, armed, motor_max_rad_s)],
        "ODOMETRY": lambda: [T.odometry(row, us)],
        "ALTITUDE": lambda: [T.altitude(row, us, home)],
    }[name]()


def great_circle(home, lat_deg: float, lon_deg: float) -> tuple[float, float]:
    """(distance m, initial bearing deg) from ``home`` to a place, on the sphere of the flat-earth conversion
    (haversine): an independent check of where telemetry puts a known offset."""
    p1, p2 = math.radians(home.lat_deg), math.radians(lat_deg)
    dl = math.radians(lon_deg - home.lon_deg)
    h = math.sin((p2 - p1) / 2) ** 2 + math.cos(p1) * math.cos(p2) * math.sin(dl / 2) ** 2
    bearing = math.atan2(math.sin(dl) * math.cos(p2),
                         math.cos(p1) * math.sin(p2) - math.sin(p1) * math.cos(p2) * math.cos(dl))
    return 2 * geodesy.EARTH_RADIUS_M * math.asin(math.sqrt(h)), math.degrees(bearing)


class Listener:
    """A QGroundControl stand-in on the shared GCS port: pymavlink parses everything that arrives."""

    def __init__(self, port: int):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 23)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True

    def drain(self) -> None:
        """Discard what the socket holds (what was sent before now)."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.05)

    def collect(self, seconds: float) -> list:
        out, end = [], time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except socket.timeout:
                continue
            out += [m for m in self.mav.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return out


def px4_crc32(data: bytes, crc: int) -> int:
    """PX4's crc32part written out bit by bit (the reflected polynomial 0xEDB88320, no inversions), an
    independent check of the _HASH_CHECK; QGroundControl's QGC::crc32 is the same function."""
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


def hovering(**params) -> Bench:
    """A Bench vehicle armed, taken off (AUTO.TAKEOFF) and holding at MIS_TAKEOFF_ALT (2.5 m)."""
    b = Bench(**params)
    b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    b.command(mavlink.MAV_CMD_NAV_TAKEOFF)
    b.run(4.5)
    assert b.vehicle.mode == modes.HOLD and b.pos_ned_m[2] == pytest.approx(-2.5, abs=0.1)
    return b


async def until(predicate, timeout_s: float, what: str, poll_s: float = 0.05) -> None:
    """Poll the async ``predicate`` every ``poll_s`` (wall s) until true; fail naming ``what`` after timeout_s."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while loop.time() < deadline:
        if await predicate():
            return
        await asyncio.sleep(poll_s)
    raise AssertionError(f"timed out waiting for {what}")


def read_param_pck(data: bytes) -> dict[str, float]:
    """QGroundControl's ParameterManager::_parseParamFile: the header, then entries (zero bytes between
    them are padding), each name completed from the previous one's first ``common`` characters."""
    magic, count, total = struct.unpack_from("<HHH", data)
    assert magic in (0x671B, 0x671C) and count == total
    at, name, out = 6, "", {}
    while len(out) < count:
        while data[at] == 0:
            at += 1
        kind, flags = data[at] & 0x0F, data[at] >> 4
        length, common = (data[at + 1] >> 4) + 1, data[at + 1] & 0x0F
        assert length + common <= 16
        name = name[:common] + data[at + 2:at + 2 + length].decode()
        at += 2 + length
        (value,) = struct.unpack_from({3: "<i", 4: "<f"}[kind], data, at)
        at += 8 if flags & 1 else 4
        out[name] = float(value)
    assert data[at:].strip(b"\0") == b""
    return out


def polyline_distance(p, points):
    best = math.inf
    for a, b in zip(points, points[1:]):
        a, b = np.asarray(a, float), np.asarray(b, float)
        u = b - a
        s = np.clip(np.dot(p - a, u) / np.dot(u, u), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(p - a - s * u)))
    return best
