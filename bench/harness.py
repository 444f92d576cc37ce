"""The vehicle's MAVLink side without sockets (``Bench``) and a pymavlink ground station (``Gcs``):
shared by the test suite (``tests/sitl_support.py``) and the fuzz driver (``python -m bench.fuzz``)."""

from __future__ import annotations

import os
import socket
import time

os.environ.setdefault("MAVLINK20", "1")  # pymavlink's mavutil speaks MAVLink 2 (before it is imported)

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from tiltsitl import core  # noqa: E402
from tiltsitl.base import airframe  # noqa: E402
from tiltsitl.base.layout import OUT  # noqa: E402
from tiltsitl.base.params import ROW  # noqa: E402
from tiltsitl.mavlink.framing import Packer, Parser  # noqa: E402
from tiltsitl.sitl.protocol import streams  # noqa: E402
from tiltsitl.sitl.protocol.autopilot import Autopilot  # noqa: E402
from tiltsitl.sitl.protocol.channel import Channel  # noqa: E402
from tiltsitl.sitl.protocol.params import ParamStore  # noqa: E402

GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
RECEIVE_BUFFER_BYTES = 4 << 20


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


class Gcs:
    """A pymavlink ground station listening on ``udpin:127.0.0.1:PORT`` (the server sends to it)."""

    def __init__(self, port: int):
        self.port = port
        self.link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=GCS_SYSTEM,
                                               source_component=GCS_COMPONENT)
        # room for a second or two of telemetry while this process waits for a core on a loaded machine
        self.link.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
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
