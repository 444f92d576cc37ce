"""Helpers for the SITL tests: the vehicle's MAVLink side without sockets (``Bench``), and the real
``tiltsitl serve`` process on free loopback ports (``Server``) with a pymavlink ground station (``Gcs``)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil speaks MAVLink 2 (before it is imported)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import modes  # noqa: E402
from tiltsitl.mavlink.framing import Packer, Parser  # noqa: E402
from tiltsitl.sitl.protocol import streams  # noqa: E402
from tiltsitl.sitl.protocol.autopilot import Autopilot  # noqa: E402
from tiltsitl.sitl.protocol.channel import Channel  # noqa: E402
from tiltsitl.sitl.protocol.params import ParamStore  # noqa: E402

GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
READY_LINE = "Ctrl-C or SIGTERM stops"
START_TIMEOUT_S = 60.0  # the first run compiles the core (numba caches it on disk afterwards)


class Bench:
    """One vehicle behind its Autopilot and one Channel: messages in as a GCS would send them (framed
    and parsed again), the simulation stepped by hand, what the vehicle sent read back."""

    def __init__(self, **params):
        self.fleet = core.Fleet.create(airframe.load(), params)
        self.store = ParamStore(self.fleet.row[0], params)
        self.channel = Channel("bench", streams.DEFAULT_RATE_HZ, int(self.store.get("MAV_SYS_ID")))
        self.autopilot = Autopilot(self.fleet, self.store, [self.channel], start_unix_s=0.0)
        self.vehicle = self.autopilot.vehicle
        self._gcs = Packer(GCS_SYSTEM, GCS_COMPONENT)
        self._parser = Parser()
        self.inbox: list = []
        self.step(1)
        self.read()  # the first telemetry

    def send(self, msg) -> list:
        """Deliver ``msg`` from the GCS; returns what the vehicle answered."""
        (decoded,) = Parser().parse(self._gcs.encode(msg))
        self.autopilot.handle(decoded, self.channel)
        return self.read()

    def command(self, command: int, *params: float, component: int = mavlink.MAV_COMP_ID_AUTOPILOT1):
        """COMMAND_LONG (unset params NaN, as MAVSDK sends them) -> (COMMAND_ACK, the other replies)."""
        p = list(params) + [float("nan")] * (7 - len(params))
        replies = self.send(mavlink.MAVLink_command_long_message(1, component, command, 0, *p))
        acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1, replies
        return acks[0], [m for m in replies if m is not acks[0]]

    def step(self, n_steps: int = 2) -> None:
        f = self.fleet
        f.advance(n_steps / f.row[0, ROW.CTL_RATE_HZ], self.vehicle.setpoint_row(f.t))
        self.autopilot.after_step()

    def run(self, seconds: float, each=None) -> None:
        """Step for ``seconds`` of simulation time; ``each()`` before every step (a setpoint stream)."""
        end = self.fleet.t + seconds
        while self.fleet.t < end - 1e-9:
            if each is not None:
                each()
            self.step()

    def read(self) -> list:
        """Messages the vehicle sent since the last read (also kept in ``inbox``)."""
        msgs = [m for p in self.channel.take() for m in self._parser.parse(p)]
        self.inbox += msgs
        return msgs

    def texts(self) -> list[str]:
        self.read()
        return joined_statustexts(self.inbox)

    @property
    def pos_ned_m(self):
        return self.fleet.out[0][OUT.pos_ned_m:OUT.pos_ned_m + 3]


def joined_statustexts(msgs) -> list[str]:
    """The texts of the STATUSTEXTs among ``msgs``, chunks of one id (MAVLink 2) joined."""
    texts, open_id = [], None
    for m in msgs:
        if m.get_type() != "STATUSTEXT":
            continue
        if m.id and m.id == open_id:
            texts[-1] += m.text
        else:
            texts.append(m.text)
        open_id = m.id or None
    return texts


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``python -m tiltsitl.cli serve ARGS`` as a context manager: waits for it to be ready, and at the
    end stops it with SIGTERM and checks that it exited cleanly (or kills it). ``lines``: its console."""

    def __init__(self, *args: str):
        self.args = ["serve", *args]
        self.lines: list[str] = []
        self.returncode: int | None = None

    def __enter__(self) -> "Server":
        self.proc = subprocess.Popen([sys.executable, "-m", "tiltsitl.cli", *self.args], stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, bufsize=1)
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()
        deadline = time.monotonic() + START_TIMEOUT_S
        while not any(READY_LINE in line for line in self.lines):
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.proc.kill()
                raise RuntimeError(f"tiltsitl serve did not start: {''.join(self.lines)}")
            time.sleep(0.02)
        return self

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line)

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(timeout=5)
        self.returncode = self.proc.returncode
        return self.returncode

    def __exit__(self, *exc) -> None:
        self.stop()

    def console(self) -> str:
        return "".join(self.lines)


class Gcs:
    """A pymavlink ground station listening on ``udpin:127.0.0.1:PORT`` (the server sends to it)."""

    def __init__(self, port: int):
        self.port = port
        self.link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSTEM,
                                               source_component=GCS_COMPONENT)
        self._statustexts: list = []

    def close(self) -> None:
        self.link.close()

    @property
    def mav(self):
        return self.link.mav

    def pump(self, timeout_s: float = 0.0):
        """Receive one message (None on timeout); STATUSTEXTs are collected in ``texts``."""
        msg = self.link.recv_match(blocking=timeout_s > 0, timeout=timeout_s)
        if msg is not None and msg.get_type() == "STATUSTEXT":
            self._statustexts.append(msg)
        return msg

    @property
    def texts(self) -> list[str]:
        return joined_statustexts(self._statustexts)

    def wait(self, type_: str, condition=lambda m: True, timeout_s: float = 10.0, each=None):
        """The next ``type_`` message that satisfies ``condition``; ``each()`` is called in between
        (to keep a setpoint stream going). Raises AssertionError on timeout."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if each is not None:
                each()
            msg = self.pump(0.02)
            if msg is not None and msg.get_type() == type_ and condition(msg):
                return msg
        raise AssertionError(f"no {type_} within {timeout_s} s; STATUSTEXT seen: {self.texts}")

    def connect(self):
        """Announce ourselves (the server replies to udpout peers anyway) and wait for the vehicle."""
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        return self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == mavlink.MAV_COMP_ID_AUTOPILOT1)

    def command(self, command: int, *params: float, component: int = mavlink.MAV_COMP_ID_AUTOPILOT1, each=None):
        """COMMAND_LONG with unset params NaN -> its COMMAND_ACK."""
        p = list(params) + [float("nan")] * (7 - len(params))
        self.mav.command_long_send(1, component, command, 0, *p)
        return self.wait("COMMAND_ACK", lambda m: m.command == command, each=each)


POSITION_YAW_MASK = 2552  # MAVSDK's set_position_ned: position and yaw valid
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


def offboard_hover(settle_s: float, z: float = -1.0, **params) -> Bench:
    """A Bench vehicle armed in OFFBOARD, streaming a hold at [0, 0, z] for ``settle_s`` simulated seconds."""
    b = Bench(**params)
    b.send(position_target(0.0, 0.0, z))
    assert b.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert b.command(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                     modes.MAIN_OFFBOARD)[0].result == mavlink.MAV_RESULT_ACCEPTED
    b.run(settle_s, each=lambda: b.send(position_target(0.0, 0.0, z)))
    return b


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
