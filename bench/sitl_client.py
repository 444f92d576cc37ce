"""A bench's side of ``tiltsitl serve``: start the server, talk MAVLink 2 to it over loopback UDP.

``serve`` runs ``tiltsitl serve --endpoint udpin:127.0.0.1:PORT --speed X`` with the project's launcher
(``tiltsitl.launch.Sitl``: ready within a deadline, exit code checked, the closing summary parsed:
packets received, speed achieved). ``Link`` sends with
pymavlink's encoder and reads the replies with a minimal frame scanner (message id, payload), so
that the measuring side stays cheap while the server sends tens of thousands of messages a second;
``Link.decode`` uses pymavlink's full parser where a message's fields matter (COMMAND_ACK, ...).
All traffic stays on 127.0.0.1 and every loop here is bounded in time.
"""

from __future__ import annotations

import select
import socket
import struct
import time

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.launch import HOST, Sitl, free_udp_port
from tiltsitl.mavlink import modes, wire

GCS_SYSTEM, GCS_COMPONENT = 255, mavlink.MAV_COMP_ID_MISSIONPLANNER
START_TIMEOUT_S = 30.0   # for the first HEARTBEAT after the server says it is ready
LOCAL_POSITION_NED = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
POSITION_TARGET_LOCAL_NED = mavlink.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED
# MAVSDK's set_position_ned: position and yaw (2552)
POSITION_ONLY_MASK = (wire.mask_of(wire.VEL_IGNORE + wire.ACC_IGNORE)
                      | mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE)
ARMED_CUSTOM = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED


def serve(speed: float, *extra: str) -> Sitl:
    """``tiltsitl serve`` listening on a free loopback port (``ports[0]``), at ``speed``; a context
    manager that stops it by SIGTERM and checks its exit code (``Sitl``)."""
    return Sitl("--endpoint", f"udpin:{HOST}:{free_udp_port()}", "--speed", f"{speed:g}", *extra)


class Link:
    """The ground station's UDP socket towards a Server (its first port), or towards ``port`` where
    vehicle ``system`` listens (one of a swarm)."""

    def __init__(self, server: Sitl | None = None, *, port: int | None = None, system: int = 1):
        self.system = system
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.connect((HOST, server.ports[0] if port is None else port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.sent = 0

    def close(self) -> None:
        self.sock.close()

    # --- sending --------------------------------------------------------------------------------

    def send(self, msg) -> None:
        self.send_raw(msg.pack(self.mav))

    def send_raw(self, packet: bytes) -> None:
        try:
            self.sock.send(packet)
            self.sent += 1
        except ConnectionRefusedError:  # the server is not listening yet
            pass

    def heartbeat(self) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def position_target(self, x: float, y: float = 0.0, z: float = -2.0):
        return mavlink.MAVLink_set_position_target_local_ned_message(
            0, self.system, 1, mavlink.MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK, x, y, z, 0, 0, 0, 0, 0, 0, 0, 0)

    def command(self, command: int, *params: float) -> mavlink.MAVLink_command_long_message:
        p = list(params) + [0.0] * (7 - len(params))
        return mavlink.MAVLink_command_long_message(self.system, 1, command, 0, *p)

    # --- receiving ------------------------------------------------------------------------------

    def datagrams(self, timeout_s: float):
        """(wall monotonic s, datagram) as they arrive, for at most ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while True:
            try:
                data = self.sock.recv(65536)
                yield time.monotonic(), data
                continue
            except (BlockingIOError, ConnectionRefusedError):
                pass
            left = end - time.monotonic()
            if left <= 0:
                return
            select.select([self.sock], [], [], min(left, 0.01))

    def drain(self) -> list[tuple[float, bytes]]:
        out = []
        while True:
            try:
                out.append((time.monotonic(), self.sock.recv(65536)))
            except (BlockingIOError, ConnectionRefusedError):
                return out

    def decode(self, data: bytes) -> list:
        return self.parser.parse_buffer(data) or []

    def wait_for(self, predicate, timeout_s: float, keepalive: bool = True):
        """The first decoded message for which predicate(msg) holds, or None after timeout_s."""
        end = time.monotonic() + timeout_s
        next_beat = 0.0
        while time.monotonic() < end:
            if keepalive and time.monotonic() >= next_beat:
                self.heartbeat()
                next_beat = time.monotonic() + 0.5
            for _, data in self.datagrams(0.05):
                for msg in self.decode(data):
                    if predicate(msg):
                        return msg
        return None

    def ack(self, command_msg, timeout_s: float = 5.0) -> int | None:
        self.send(command_msg)
        ack = self.wait_for(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command_msg.command, timeout_s)
        return None if ack is None else ack.result


def headed_frames(data: bytes):
    """(system id, sequence number, message id, payload bytes) of every MAVLink 2 frame in a datagram
    (payload zero-truncated): a scan of the headers, cheap enough for a swarm's telemetry."""
    i, n = 0, len(data)
    while i + wire.V2_HEADER_BYTES <= n and data[i] == wire.V2_MAGIC:
        length, incompat = data[i + 1], data[i + 2]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        yield data[i + 5], data[i + 4], msgid, data[i + wire.V2_HEADER_BYTES:i + wire.V2_HEADER_BYTES + length]
        signature = wire.SIGNATURE_BYTES if incompat & mavlink.MAVLINK_IFLAG_SIGNED else 0
        i += wire.V2_HEADER_BYTES + length + wire.CHECKSUM_BYTES + signature


def frames(data: bytes):
    """(message id, payload bytes) of every MAVLink 2 frame in a datagram (payload zero-truncated)."""
    for _, _, msgid, payload in headed_frames(data):
        yield msgid, payload


def time_boot_ms(payload: bytes) -> int:
    """The leading uint32 time_boot_ms of LOCAL_POSITION_NED / POSITION_TARGET_LOCAL_NED / ATTITUDE ..."""
    return struct.unpack_from("<I", payload.ljust(4, b"\0"))[0]


def target_x(payload: bytes) -> float:
    """POSITION_TARGET_LOCAL_NED.x (float32 after time_boot_ms)."""
    return struct.unpack_from("<f", payload.ljust(8, b"\0"), 4)[0]


def connect(link: Link, timeout_s: float = START_TIMEOUT_S) -> bool:
    """Heartbeats until the server answers with its own (it starts sending to us only then)."""
    return link.wait_for(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == link.system,
                         timeout_s) is not None


def start_offboard(link: Link, z_m: float = -2.0, x_m: float = 0.0, timeout_s: float = 5.0) -> None:
    """Stream a position target, arm, and switch to OFFBOARD (PX4's order); raises if refused (or
    unanswered within ``timeout_s`` per command)."""
    for _ in range(10):
        link.send(link.position_target(x_m, 0.0, z_m))
        time.sleep(0.02)
    if link.ack(link.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1), timeout_s) != mavlink.MAV_RESULT_ACCEPTED:
        raise RuntimeError("the SITL refused to arm")
    link.send(link.position_target(x_m, 0.0, z_m))
    result = link.ack(link.command(mavlink.MAV_CMD_DO_SET_MODE, ARMED_CUSTOM, modes.MAIN_OFFBOARD), timeout_s)
    if result != mavlink.MAV_RESULT_ACCEPTED:
        raise RuntimeError(f"the SITL refused OFFBOARD (result {result})")
