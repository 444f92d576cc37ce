"""The ground station's MAVLink client: one thin layer over a pymavlink connection.

``Link.open(url)`` connects (any pymavlink URL: ``udpin:127.0.0.1:14550``, ``udpout:...``, ``tcp:...``);
``wait_vehicle`` waits for the autopilot's HEARTBEAT; ``set_param`` sets a parameter and checks its
PARAM_VALUE echo; ``command`` sends a COMMAND_LONG and waits for its COMMAND_ACK, repeating it as
MAVSDK does; ``arm``/``disarm``/``set_mode`` are commands. ``poll`` reads whatever has arrived and
keeps ``state`` (the vehicle as its messages describe it) up to date.

Every packet received and sent goes to ``log`` (a ``tiltsitl.telemetry.tlog.TlogWriter``) if one is set, as
MAVProxy records a link (flushed twice a second, also while nothing arrives).

With ``signing`` (a ``tiltsitl.mavlink.signing.Signing``) every packet sent is signed (MAVLink 2) and
only correctly signed messages of the vehicle are taken (the others are logged, not decoded). Timeouts are wall-clock seconds: they concern the link, not the vehicle,
whose own time (``state.time_boot_ms``) is what missions are scheduled by.

Errors are ``LinkError`` subclasses whose text says what was asked, what came back and what to check.
"""

from __future__ import annotations

import math
import socket
import time
from dataclasses import dataclass, field

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.mavlink import modes
from tiltsitl.mavlink.framing import Packer
from tiltsitl.mavlink.wire import (
    CHECKSUM_BYTES,
    SIGNATURE_BYTES,
    V1_HEADER_BYTES,
    V1_MAGIC,
    V2_HEADER_BYTES,
    V2_MAGIC,
    LOCKSTEP_COMMAND,
    LOCKSTEP_RELEASE,
    LOCKSTEP_TAKE,
    is_parameter,
    param_ext_set,
    param_ext_value,
    param_set,
    param_value_of,
    refused_param,
    statustext_text,
)

GCS_SYSTEM_ID = 255                                   # QGroundControl's and MAVProxy's default
GCS_COMPONENT_ID = mavlink.MAV_COMP_ID_MISSIONPLANNER
HEARTBEAT_PERIOD_S = 1.0                              # our own HEARTBEAT, wall clock
LINK_LOST_S = 3.0                                     # no vehicle HEARTBEAT for this long: the link is lost
ABORT_LAND_TIMEOUT_S = 10.0                           # wall seconds for the landing after Ctrl-C or an error
COMMAND_TIMEOUT_S = 0.5                               # per attempt (MAVSDK: 0.5 s ...)
COMMAND_ATTEMPTS = 5                                  # ... and 4 repeats
PARAM_TIMEOUT_S = 0.5                                 # PARAM_SET re-sent after this long without its echo ...
PARAM_DEADLINE_S = 10.0                               # ... until this long in all (a loaded vehicle is slow)
PARAM_REFUSAL_GRACE_S = 0.1                           # after a refusal: time for the PARAM_VALUE of the kept value
PARAM_ATTEMPTS = 3                                    # rounds of PARAM_REQUEST_READ for a parameter list
POLL_SLICE_S = 0.05                                   # longest single wait inside a blocking call
STATUSTEXT_KEPT = 50
# a poll returns after this many (the caller's loop goes on); the vehicle sends one packet per datagram
# (as PX4), so this is a poll's packets too: 2048 are some 2 simulated seconds of one vehicle's telemetry
MAX_DATAGRAMS_PER_POLL = 2048
RECEIVE_BUFFER_BYTES = 8 << 20                        # UDP socket buffer: room while we plot between runs
# Messages the link decodes; every other packet is only logged (the flight's reader decodes it later),
# which keeps a ground station in Python well ahead of a vehicle at 10x real time.
DECODED = frozenset({"HEARTBEAT", "LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED",
                     "ATTITUDE_TARGET", "EXTENDED_SYS_STATE", "STATUSTEXT", "PARAM_VALUE", "COMMAND_ACK",
                     "TIMESYNC", "MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT",
                     "MISSION_ITEM_INT", "MISSION_CURRENT", "MISSION_ITEM_REACHED", "HOME_POSITION",
                     "PARAM_EXT_ACK"})

RESULT_NAMES = {k: e.name for k, e in mavlink.enums["MAV_RESULT"].items()}
COMMAND_NAMES = {k: e.name for k, e in mavlink.enums["MAV_CMD"].items()}


class LinkError(RuntimeError):
    """Something the vehicle did not do or did not answer; the text says what."""


class NoVehicle(LinkError):
    """No autopilot HEARTBEAT arrived in time."""


class LinkLost(LinkError):
    """The vehicle's HEARTBEAT stopped for LINK_LOST_S."""


class ParamRefused(LinkError):
    """A PARAM_SET was not echoed with the value asked for."""

    def __init__(self, name: str, value: float, echoed: float | None, reason: str):
        self.name, self.value, self.echoed, self.reason = name, value, echoed, reason
        got = "no PARAM_VALUE echo" if echoed is None else f"the vehicle kept {echoed:g}"
        super().__init__(f"parameter {name} = {value:g} refused ({got}): {reason}")


class CommandFailed(LinkError):
    """A command was not accepted (or never acknowledged)."""

    def __init__(self, command: int, result: int | None, reason: str = ""):
        self.command, self.result = command, result
        what = "no COMMAND_ACK" if result is None else RESULT_NAMES.get(result, str(result))
        super().__init__(f"{command_name(command)} failed: {what}" + (f" ({reason})" if reason else ""))


def command_name(command: int) -> str:
    return COMMAND_NAMES.get(command, f"command {command}")


def float32(value: float) -> float:
    """``value`` as it travels in a MAVLink float field."""
    return float(np.float32(value))


@dataclass
class VehicleState:
    """The vehicle as its messages describe it. Times: ``time_boot_ms`` the vehicle's latest clock
    reading (any message with time_boot_ms, or time_usec since boot); ``heartbeat_wall_s`` the
    monotonic wall time of its latest HEARTBEAT (None before the first)."""

    system_id: int | None = None
    component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1
    heartbeat_wall_s: float | None = None
    armed: bool = False
    custom_mode: int = 0
    system_status: int = mavlink.MAV_STATE_UNINIT
    landed_state: int = mavlink.MAV_LANDED_STATE_UNDEFINED
    time_boot_ms: int | None = None
    local_position: object = None       # latest LOCAL_POSITION_NED
    attitude: object = None             # latest ATTITUDE_QUATERNION
    position_target: object = None      # latest POSITION_TARGET_LOCAL_NED (what the vehicle tracks)
    attitude_target: object = None      # latest ATTITUDE_TARGET
    params: dict[str, float] = field(default_factory=dict)
    statustexts: list[str] = field(default_factory=list)   # the latest STATUSTEXT_KEPT texts (chunks joined) ...
    statustext_count: int = 0                                # ... of this many so far
    statustext_chunk_id: int = 0                             # id of the latest chunked text (0: none open)

    def texts_since(self, count: int) -> list[str]:
        """The STATUSTEXTs that arrived after the first ``count`` (as many as are kept)."""
        new = self.statustext_count - count
        return self.statustexts[-new:] if new > 0 else []

    @property
    def mode_name(self) -> str:
        return modes.name_of(self.custom_mode)


def update(state: VehicleState, msg, wall_s: float) -> None:
    """Fold one message of the vehicle into ``state``."""
    kind = msg.get_type()
    if hasattr(msg, "time_boot_ms"):
        state.time_boot_ms = int(msg.time_boot_ms)
    if kind == "HEARTBEAT":
        if msg.autopilot == mavlink.MAV_AUTOPILOT_INVALID:
            return
        state.system_id = msg.get_srcSystem()
        state.heartbeat_wall_s = wall_s
        state.armed = bool(msg.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
        state.custom_mode = int(msg.custom_mode)
        state.system_status = int(msg.system_status)
    elif kind == "LOCAL_POSITION_NED":
        state.local_position = msg
    elif kind == "ATTITUDE_QUATERNION":
        state.attitude = msg
    elif kind == "POSITION_TARGET_LOCAL_NED":
        state.position_target = msg
    elif kind == "ATTITUDE_TARGET":
        state.attitude_target = msg
    elif kind == "EXTENDED_SYS_STATE":
        state.landed_state = int(msg.landed_state)
    elif kind == "PARAM_VALUE":
        if is_parameter(msg):   # not the _HASH_CHECK that starts a list
            state.params[statustext_text(msg.param_id)] = param_value_of(msg)
    elif kind == "STATUSTEXT":
        text, chunk_id = statustext_text(msg.text), int(getattr(msg, "id", 0))
        if chunk_id and chunk_id == state.statustext_chunk_id and state.statustexts:
            state.statustexts[-1] += text   # the next chunk of the same text (MAVLink 2: one id, chunk_seq 1, 2, ...)
        else:
            state.statustexts = (state.statustexts + [text])[-STATUSTEXT_KEPT:]
            state.statustext_count += 1
        state.statustext_chunk_id = chunk_id


def _refuses(statustext, name: str) -> bool:
    """Whether a STATUSTEXT is the vehicle's refusal of parameter ``name`` (names are case-insensitive)."""
    return (refused_param(statustext_text(statustext.text)) or "").upper() == name.upper()


DECODED_IDS = frozenset(getattr(mavlink, f"MAVLINK_MSG_ID_{name}") for name in DECODED)


@dataclass(frozen=True)
class Frame:
    """One MAVLink packet as received: its bytes and the header fields needed to route it."""

    data: bytes
    msgid: int
    system_id: int
    component_id: int


def split_frames(buf: bytes) -> tuple[list[Frame], bytes]:
    """Whole MAVLink 1/2 packets at the front of ``buf`` and the bytes left over (a packet cut short).
    Bytes that start no packet are skipped. Checksums are not looked at here (``decode`` does)."""
    frames, i, n = [], 0, len(buf)
    while i < n:
        magic = buf[i]
        if magic == V2_MAGIC:
            if n - i < V2_HEADER_BYTES:
                break
            size = V2_HEADER_BYTES + buf[i + 1] + CHECKSUM_BYTES + (
                SIGNATURE_BYTES if buf[i + 2] & mavlink.MAVLINK_IFLAG_SIGNED else 0)
            if n - i < size:
                break
            msgid = buf[i + 7] | buf[i + 8] << 8 | buf[i + 9] << 16
            frames.append(Frame(bytes(buf[i:i + size]), msgid, buf[i + 5], buf[i + 6]))
        elif magic == V1_MAGIC:
            if n - i < V1_HEADER_BYTES:
                break
            size = V1_HEADER_BYTES + buf[i + 1] + CHECKSUM_BYTES
            if n - i < size:
                break
            frames.append(Frame(bytes(buf[i:i + size]), buf[i + 5], buf[i + 3], buf[i + 4]))
        else:
            i += 1
            continue
        i += size
    return frames, bytes(buf[i:])


class Link:
    """A connection to one vehicle. Build it with ``Link.open``; ``close`` it (or use ``with``)."""

    def __init__(self, conn, url: str, *, log=None, system_id: int = GCS_SYSTEM_ID,
                 component_id: int = GCS_COMPONENT_ID, clock=time.monotonic, signing=None):
        self.conn = conn
        self.url = url
        self.log = log
        self.state = VehicleState()
        self.clock = clock
        self._packer = Packer(system_id, component_id)
        self._decoder = mavlink.MAVLink(None)
        self._leftover = b""
        self._last_heartbeat_sent_s = -math.inf
        self._listeners: list = []
        self.decode_errors = 0
        self.link_lost_s = LINK_LOST_S   # a lossy link may be given longer (each heartbeat lost at random)
        self.ticker = None   # called at every poll, whoever polls: the lockstep clock's pump (gcs/fly.py)
        self.signing = signing
        if signing is not None:
            signing.attach(self._packer.mav)
            signing.attach(self._decoder)

    @classmethod
    def open(cls, url: str, *, log=None, system_id: int = GCS_SYSTEM_ID,
             component_id: int = GCS_COMPONENT_ID, signing=None) -> "Link":
        try:
            conn = mavutil.mavlink_connection(url, source_system=system_id, source_component=component_id,
                                              dialect="common", robust_parsing=True, autoreconnect=False)
        except OSError as e:
            raise LinkError(f"cannot open {url}: {e.strerror or e}") from e
        except Exception as e:  # noqa: BLE001 - pymavlink raises bare Exceptions for bad URLs
            raise LinkError(f"cannot open {url}: {e}") from e
        sock = getattr(conn, "port", None)
        if hasattr(sock, "setsockopt"):
            try:
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
            except OSError:
                pass  # the system's default then
        return cls(conn, url, log=log, system_id=system_id, component_id=component_id, signing=signing)

    def close(self) -> None:
        try:
            self.conn.close()
        except OSError:
            pass

    def __enter__(self) -> "Link":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- bytes in and out ---------------------------------------------------------------------

    def send(self, msg) -> None:
        """Send one message (and log it)."""
        if self.signing is not None:
            self.signing.tick(time.time())
        packet = self._packer.encode(msg)
        if self.log is not None:
            self.log.write(packet, time.time_ns() // 1000)
        self.conn.write(packet)

    def poll(self, timeout_s: float = 0.0) -> list:
        """Every message that has arrived (waiting up to ``timeout_s`` for the first); each is logged
        and folded into ``state``. Sends our HEARTBEAT when one is due."""
        self._heartbeat_if_due()
        if self.log is not None:
            self.log.flush_if_due()
        got = self._drain()
        if not got and timeout_s > 0:
            self.conn.select(timeout_s)
            got = self._drain()
        if self.ticker is not None:
            self.ticker()
        return got

    def add_listener(self, fn) -> None:
        """``fn(msg)`` is called for every message received from the vehicle."""
        self._listeners.append(fn)

    def remove_listener(self, fn) -> None:
        self._listeners.remove(fn)

    def _drain(self) -> list:
        """Read up to MAX_DATAGRAMS_PER_POLL reads, log every packet, decode the DECODED ones of the vehicle."""
        got = []
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                data = self.conn.recv(mavutil.UDP_MAX_PACKET_LEN)
            except (ConnectionError, OSError):
                break
            if not data:
                break
            frames, self._leftover = split_frames(self._leftover + bytes(data))
            stamp_us = time.time_ns() // 1000
            for frame in frames:
                if self.log is not None:
                    self.log.write(frame.data, stamp_us)
                msg = self._decode(frame)
                if msg is not None:
                    got.append(msg)
        return got

    def _decode(self, frame: Frame):
        """The vehicle's message in ``frame`` (folded into ``state``, given to the listeners), or None."""
        if frame.msgid not in DECODED_IDS:
            return None
        if (self.state.system_id is not None and frame.system_id != self.state.system_id) \
                or frame.component_id != self.state.component_id:
            return None
        try:
            msg = self._decoder.decode(bytearray(frame.data))
        except Exception:  # noqa: BLE001 - pymavlink raises MAVError and struct errors on bad packets
            self.decode_errors += 1
            return None
        update(self.state, msg, self.clock())
        for fn in list(self._listeners):
            fn(msg)
        return msg

    def _heartbeat_if_due(self) -> None:
        now = self.clock()
        if now - self._last_heartbeat_sent_s >= HEARTBEAT_PERIOD_S:
            self._last_heartbeat_sent_s = now
            self.send(mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                        0, 0, mavlink.MAV_STATE_ACTIVE, 3))

    # --- waiting ----------------------------------------------------------------------------------

    def wait_vehicle(self, timeout_s: float) -> VehicleState:
        """Block until an autopilot HEARTBEAT arrives; NoVehicle after ``timeout_s``."""
        deadline = self.clock() + timeout_s
        while self.state.heartbeat_wall_s is None:
            if self.clock() >= deadline:
                raise NoVehicle(f"no vehicle heartbeat on {self.url} within {timeout_s:g} s; is the vehicle "
                                f"(tiltsitl serve) running and sending to this address?")
            self.poll(POLL_SLICE_S)
        return self.state

    def check_alive(self) -> None:
        """LinkLost when the vehicle's HEARTBEAT is overdue by LINK_LOST_S."""
        last = self.state.heartbeat_wall_s
        if last is not None and self.clock() - last > self.link_lost_s:
            raise LinkLost(f"link lost: no heartbeat from system {self.state.system_id} on {self.url} "
                           f"for {self.clock() - last:.1f} s")

    def wait_for(self, predicate, timeout_s: float, what: str, on_poll=None):
        """Poll until ``predicate(msg)`` holds for a received message (returned) or, with a None
        message, for the state alone; LinkError naming ``what`` after ``timeout_s``.
        ``on_poll()`` runs between polls (to keep a setpoint stream alive, say)."""
        deadline = self.clock() + timeout_s
        while True:
            for msg in self.poll(POLL_SLICE_S if on_poll is None else 0.002):
                if predicate(msg):
                    return msg
            if predicate(None):
                return None
            self.check_alive()
            if on_poll is not None:
                on_poll()
            if self.clock() >= deadline:
                raise LinkError(f"timed out after {timeout_s:g} s waiting for {what}")

    # --- commands ---------------------------------------------------------------------------------

    def command(self, command: int, *params: float, attempts: int = COMMAND_ATTEMPTS,
                timeout_s: float = COMMAND_TIMEOUT_S, on_poll=None):
        """COMMAND_LONG to the vehicle, repeated (confirmation 0, 1, ...) until a COMMAND_ACK; returns
        the accepting COMMAND_ACK or raises CommandFailed (with the vehicle's STATUSTEXT as the reason)."""
        p = (list(params) + [0.0] * 7)[:7]
        texts_before = self.state.statustext_count
        for attempt in range(attempts):
            self.send(mavlink.MAVLink_command_long_message(self._target_system(), self.state.component_id,
                                                           command, attempt, *p))
            deadline = self.clock() + timeout_s
            while self.clock() < deadline:
                for msg in self.poll(0.002 if on_poll else POLL_SLICE_S / 5):
                    if msg.get_type() != "COMMAND_ACK" or msg.command != command:
                        continue
                    if msg.result == mavlink.MAV_RESULT_IN_PROGRESS:
                        deadline = self.clock() + timeout_s
                        continue
                    if msg.result == mavlink.MAV_RESULT_ACCEPTED:
                        return msg
                    raise CommandFailed(command, msg.result, self._texts_since(texts_before))
                self.check_alive()
                if on_poll is not None:
                    on_poll()
        raise CommandFailed(command, None, f"{attempts} attempts, {timeout_s:g} s each")

    def arm(self, **kw) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, **kw)

    def disarm(self, **kw) -> None:
        self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, **kw)

    def land_and_disarm(self, timeout_s: float, on_poll=None) -> None:
        """LAND if in the air, wait (``timeout_s``) until on the ground, disarm."""
        state = self.state
        self.wait_for(lambda m: state.landed_state != mavlink.MAV_LANDED_STATE_UNDEFINED, 5.0,
                      "EXTENDED_SYS_STATE (landed state)")
        if state.landed_state != mavlink.MAV_LANDED_STATE_ON_GROUND:
            self.command(mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan, on_poll=on_poll)
            self.wait_for(lambda m: state.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND, timeout_s,
                          "the vehicle to land")
        if state.armed:
            self.disarm()
            self.wait_for(lambda m: not state.armed, 5.0, "the vehicle to disarm")

    def abort_landing(self, say) -> bool:
        """After Ctrl-C or an error in the air: land and disarm (within ABORT_LAND_TIMEOUT_S); True once done.
        A failure, or a second Ctrl-C, is said (``say(text)``), not raised: what ended the flight goes on."""
        try:
            say("\naborting: landing")
            self.land_and_disarm(ABORT_LAND_TIMEOUT_S)
            return True
        except (LinkError, KeyboardInterrupt) as e:
            say(f"could not land: {e}")
            return False

    def set_mode(self, custom_mode: int, **kw) -> None:
        """DO_SET_MODE with a PX4 custom mode (tiltsitl.mavlink.modes), as MAVSDK sends it."""
        main, sub = modes.split(custom_mode)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.state.armed else 0)
        self.command(mavlink.MAV_CMD_DO_SET_MODE, base, main, sub, **kw)

    # --- parameters -------------------------------------------------------------------------------

    def fetch_params(self, timeout_s: float = 5.0, rounds: int = PARAM_ATTEMPTS) -> dict[str, float]:
        """PARAM_REQUEST_LIST (again when nothing of it came), then PARAM_REQUEST_READ for any index that did
        not arrive; returns name -> value of every parameter. LinkError when the list stays incomplete."""
        seen: set[int] = set()
        count: list[int | None] = [None]

        def note(msg) -> None:
            if msg.get_type() == "PARAM_VALUE" and is_parameter(msg):
                seen.add(int(msg.param_index))
                count[0] = int(msg.param_count)

        def complete(msg) -> bool:
            return count[0] is not None and len(seen) >= count[0]

        self.add_listener(note)
        try:
            self.send(mavlink.MAVLink_param_request_list_message(self._target_system(), self.state.component_id))
            for attempt in range(rounds + 1):
                try:
                    self.wait_for(complete, timeout_s if attempt == 0 else PARAM_TIMEOUT_S * 2, "")
                    return dict(self.state.params)
                except LinkError:
                    if count[0] is None:   # nothing came: the list was lost whole (a full receive buffer,
                        # one packet a datagram at 10x telemetry): ask for it again, as QGroundControl does
                        self.send(mavlink.MAVLink_param_request_list_message(self._target_system(),
                                                                             self.state.component_id))
                        continue
                for index in sorted(set(range(count[0])) - seen):
                    self.send(mavlink.MAVLink_param_request_read_message(
                        self._target_system(), self.state.component_id, b"", index))
        finally:
            self.remove_listener(note)
        got = "none" if count[0] is None else f"{len(seen)} of {count[0]}"
        raise LinkError(f"the vehicle did not send its parameter list ({got} PARAM_VALUE received)")

    def set_param(self, name: str, value: float, *, timeout_s: float = PARAM_TIMEOUT_S,
                  deadline_s: float = PARAM_DEADLINE_S, on_poll=None) -> float:
        """PARAM_SET, re-sent every ``timeout_s`` until its PARAM_VALUE echo arrives (the parameter
        protocol: either message may be lost); returns the echoed value. ParamRefused, naming the
        parameter, the echo and the vehicle's STATUSTEXTs (its reason), when the echo carries another
        value (the vehicle kept its own), when a STATUSTEXT is the vehicle's refusal of this parameter
        (``wire.refused_param``: other texts, "Cannot keep up" say, end nothing), or after ``deadline_s``."""
        texts_before = self.state.statustext_count
        echoed, refused = None, False
        end = self.clock() + deadline_s
        sent = 0
        while self.clock() < end:
            self.send(param_set(self._target_system(), self.state.component_id, name, value))
            sent += 1
            resend = min(end, self.clock() + timeout_s)
            while self.clock() < resend:
                for msg in self.poll(0.002 if on_poll else POLL_SLICE_S / 5):
                    if msg.get_type() == "PARAM_VALUE" and statustext_text(msg.param_id) == name:
                        echoed = param_value_of(msg)
                        if echoed == float32(value):
                            return echoed
                        raise ParamRefused(name, value, echoed, self._refusal(texts_before))
                    if msg.get_type() == "STATUSTEXT" and _refuses(msg, name):
                        refused = True
                        end = resend = min(resend, self.clock() + PARAM_REFUSAL_GRACE_S)  # its echo may follow
                self.check_alive()
                if on_poll is not None:
                    on_poll()
        said = self._texts_since(texts_before)
        if refused:
            raise ParamRefused(name, value, echoed, said)
        raise ParamRefused(name, value, echoed, f"no answer to {sent} PARAM_SETs in {deadline_s:g} s"
                                                + (f" (the vehicle said: {said})" if said else ""))

    def set_param_exact(self, name: str, value: float, *, timeout_s: float = PARAM_TIMEOUT_S,
                        deadline_s: float = PARAM_DEADLINE_S) -> float:
        """PARAM_EXT_SET with a REAL64 value (``wire.param_ext_set``: no float32 rounding, as a lockstep flight
        needs to equal its headless twin), re-sent every ``timeout_s`` until its PARAM_EXT_ACK; returns the
        value in force. ParamRefused (with the vehicle's STATUSTEXT) when the ACK is no PARAM_ACK_ACCEPTED of
        that value, or after ``deadline_s``."""
        texts_before = self.state.statustext_count
        end = self.clock() + deadline_s
        while self.clock() < end:
            self.send(param_ext_set(self._target_system(), self.state.component_id, name, value))
            resend = min(end, self.clock() + timeout_s)
            while self.clock() < resend:
                for msg in self.poll(POLL_SLICE_S / 5):
                    if msg.get_type() != "PARAM_EXT_ACK" or statustext_text(msg.param_id).upper() != name.upper():
                        continue
                    got = param_ext_value(msg)
                    if msg.param_result == mavlink.PARAM_ACK_ACCEPTED and got == value:
                        return got
                    raise ParamRefused(name, value, got, self._refusal(texts_before))
                self.check_alive()
        raise ParamRefused(name, value, None, f"no PARAM_EXT_ACK in {deadline_s:g} s")

    def lockstep(self, take: bool, hold_ms: float = 0.0, **kw):
        """Take (or give back) the vehicle's lockstep clock (``wire.LOCKSTEP_COMMAND``; serve --lockstep):
        its COMMAND_ACK, or CommandFailed (UNSUPPORTED: the vehicle runs without --lockstep)."""
        return self.command(LOCKSTEP_COMMAND, LOCKSTEP_TAKE if take else LOCKSTEP_RELEASE, hold_ms, **kw)

    def _refusal(self, texts_before: int) -> str:
        return self._texts_since(texts_before) or "the vehicle gave no reason"

    def _texts_since(self, count: int) -> str:
        return "; ".join(self.state.texts_since(count))

    @property
    def own_ids(self) -> tuple[int, int]:
        """(system, component) this ground station sends with (the vehicle addresses its replies to them)."""
        return self._packer.system_id, self._packer.mav.srcComponent

    def _target_system(self) -> int:
        return self.state.system_id if self.state.system_id is not None else 1
