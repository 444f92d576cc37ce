"""The MAVLink side of the vehicle: decoded messages in, messages out on its channels.

``handle(msg, channel)`` answers one incoming message (commands, setpoints, parameters, the
requests MAVSDK and MAVProxy make on connect); ``after_step()`` runs after every advance of the
core: the vehicle's failsafe and mode logic, then the telemetry that is due on each channel.
Replies go to the channel the request came on, events (STATUSTEXT, parameter changes) to all.
No sockets and no clocks: the shell (``server``) moves the channels' packets and paces the steps.
"""

from __future__ import annotations

import math
import struct
import traceback
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import core
from tiltsitl.base import math3d as m3
from tiltsitl.base.geodesy import Home
from tiltsitl.base.layout import CTRL, OUT, STATE
from tiltsitl.base.params import BY_NAME, ROW
from tiltsitl.mavlink import checks, modes, wire
from tiltsitl.mavlink.checks import is_whole
from tiltsitl.mavlink.wire import RESET_POSE_COMMAND
from tiltsitl.sitl.flight import geofence
from tiltsitl.sitl.flight.actuators import ActuatorMonitor
from tiltsitl.sitl.flight.failures import Failures
from tiltsitl.sitl.flight.motor_failure import FlyOn
from tiltsitl.sitl.flight.plan_fence import ZoneMonitor
from tiltsitl.sitl.flight.setpoints import SetpointError, global_as_local
from tiltsitl.sitl.flight.vehicle import Vehicle
from tiltsitl.sitl.lockstep import source as lockstep_holder
from tiltsitl.sitl.protocol import params as param_protocol
from tiltsitl.sitl.protocol import replies as messages
from tiltsitl.sitl.protocol import streams
from tiltsitl.sitl.protocol.logs import LogService
from tiltsitl.sitl.protocol.channel import Channel
from tiltsitl.sitl.protocol.ftp import FtpServer
from tiltsitl.sitl.protocol.health import LinkHealth
from tiltsitl.sitl.protocol.missions import MissionService
from tiltsitl.sitl.protocol.nav_commands import NavCommands
from tiltsitl.sitl.protocol.payload_commands import PayloadCommands
from tiltsitl.sitl.protocol.throttle import Throttle
from tiltsitl.telemetry import batch_encoder
from tiltsitl.telemetry import messages as telemetry

AUTOPILOT = mavlink.MAV_COMP_ID_AUTOPILOT1
BROADCAST = 0
FORCE_MAGIC = 21196                   # PX4: param2 of COMPONENT_ARM_DISARM that skips the checks
ARM, DISARM = 1.0, 0.0
SETPOINT_WARN_PERIOD_S = 5.0          # a bad setpoint stream is reported at most this often (sim s)
SETPOINT_TYPES = ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT", "SET_ATTITUDE_TARGET")
HANDLER_ERRORS_PRINTED = 5            # tracebacks of failing handlers shown on the console
TEXT_REPEAT_S, TEXT_BURST = 1.0, 10   # STATUSTEXT below CRITICAL: a text once, and 10 texts in all, per 1 sim s

Reply = tuple[int, list]              # (MAV_RESULT, messages to send after the COMMAND_ACK)

BATCHED = messages.BATCHED_STREAMS   # the streams framed in one pass with the OUT rows (batch_encoder)
STATUS_NAMES = frozenset(messages.STATUS_STREAMS)
PAYLOAD_NAMES = frozenset({"ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW"})   # they read payload.values()
GNSS_NAMES = frozenset({"GPS_RAW_INT"})   # the streams that read the sensor model (telemetry.gnss_values)


class Autopilot:
    """One simulated vehicle behind MAVLink. ``channels``: every link (the endpoints and the log);
    ``console(text)`` shows the vehicle's STATUSTEXT to whoever runs the server."""

    def __init__(self, fleet: core.Fleet, store: param_protocol.ParamStore, channels: list[Channel], *,
                 start_unix_s: float, console: Callable[[str], None] = lambda text: None):
        self.fleet = fleet
        self.params = store
        self._home: tuple[int, Home | None] = (-1, None)   # (store.changes, home) of ``home``
        self._gnss: tuple[int, dict] = (-1, {})   # (store.changes, telemetry.gnss_values) of ``gnss_values``
        af = fleet.airframe
        self.vehicle = Vehicle(store, af)
        self.channels = channels
        self.console = console
        self.start_unix_s = start_unix_s
        self.handler_errors = 0
        self.telemetry_errors: dict[str, int] = {}
        self._row = fleet.row[0]
        self._out = fleet.out[0]
        self._statustext_id = 0
        # hostile input: refused setpoints (reported per message and field, throttled), link health, fence
        self.rejected_setpoints = 0
        self._rejections = Throttle(SETPOINT_WARN_PERIOD_S)
        self._texts = Throttle(TEXT_REPEAT_S, TEXT_BURST)
        self.texts_held = 0
        self.link_health = LinkHealth()
        self._fence = geofence.Monitor()
        self._zones = ZoneMonitor()
        self.actuators = ActuatorMonitor()   # saturation and a failed motor, told
        self.failures = Failures(store, fleet.row[0], self.vehicle, af.gravity_m_s2)   # MAV_CMD_INJECT_FAILURE
        self.vehicle.fly_on = FlyOn(store, af, self.vehicle)   # a failed motor detected, flown on three rotors
        self._ftp: dict[str, FtpServer] = {}   # MAVFTP servers by channel name
        self.signing = None                  # a signing.Signing when the links are signed (the shell's)
        self.lockstep = None                 # a lockstep.Gate under serve --lockstep (the shell's)
        # OUT-row telemetry waits here until ``flush_rows`` when the shell batches it over several steps
        self.defer_rows = False
        self._rows: list = []
        self._row_jobs: list[tuple[Channel, batch_encoder.Job]] = []
        self._motor_max_rad_s = fleet.airframe.motor_max_rad_s
        self._gravity_m_s2 = fleet.airframe.gravity_m_s2
        self._handlers = {
            "COMMAND_LONG": self._on_command_long,
            "HEARTBEAT": self._on_heartbeat,
            "SETUP_SIGNING": self._on_setup_signing,
            "COMMAND_INT": self._on_command_int,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_position_target,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_global_position_target,
            "MANUAL_CONTROL": self._on_manual_control,
            "SET_ATTITUDE_TARGET": self._on_attitude_target,
            "FOLLOW_TARGET": self._on_follow_target,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "PING": self._on_ping,
            "TIMESYNC": self._on_timesync,
            "FILE_TRANSFER_PROTOCOL": self._on_ftp,
            "V2_EXTENSION": self._on_extension,   # the exact setpoint (wire.exact_setpoint)
            "PARAM_EXT_SET": self._on_param_ext_set,
        }
        self.missions = MissionService(self)   # missions.py: the mission microservice and commands
        self._handlers.update(self.missions.handlers)
        self.payload = PayloadCommands(self)   # payload_commands.py: DO_SET_ACTUATOR, the payload outputs
        self.logs = LogService(console=console)   # logs.py: the log files (the shell sets logs.store), their download
        self._handlers.update(self.logs.handlers)
        self._commands: dict[int, Callable[[list, object, Channel], Reply]] = {
            mavlink.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            mavlink.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            mavlink.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            mavlink.MAV_CMD_NAV_LAND: lambda p, msg, ch: (self.vehicle.land(self.time_s), []),
            mavlink.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            mavlink.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            mavlink.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            mavlink.MAV_CMD_GET_HOME_POSITION: lambda p, msg, ch: self._request(mavlink.MAVLINK_MSG_ID_HOME_POSITION),
            mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
                lambda p, msg, ch: self._request(mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION),
            mavlink.MAV_CMD_REQUEST_PROTOCOL_VERSION: lambda p, msg, ch: self._request(wire.ProtocolVersion.id),
            RESET_POSE_COMMAND: self._cmd_reset_pose,
            mavlink.MAV_CMD_INJECT_FAILURE: self._cmd_inject_failure,
            wire.LOCKSTEP_COMMAND: self._cmd_lockstep,
            **self.missions.commands,
            **NavCommands(self).commands,
            **self.payload.commands,
        }
        missing = set(streams.NAMES) - set(BATCHED)
        if missing:
            raise RuntimeError(f"no builder for the streams {sorted(missing)}")
        self._sync()

    # --- state ------------------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        return self.fleet.t

    @property
    def system_id(self) -> int:
        return int(self.params.get("MAV_SYS_ID"))

    @property
    def home(self) -> Home:
        """SIM_HOME_* (made again only after a parameter changed: telemetry reads it at every row)."""
        if self._home[0] != self.params.changes:
            get = self.params.get
            self._home = (self.params.changes, Home(get("SIM_HOME_LAT"), get("SIM_HOME_LON"),
                                                              get("SIM_HOME_ALT")))
        return self._home[1]

    def gnss_values(self) -> dict:
        """What GPS_RAW_INT reads of the sensor model (made again only after a parameter changed)."""
        if self._gnss[0] != self.params.changes:
            self._gnss = (self.params.changes, telemetry.gnss_values(self._row))
        return self._gnss[1]

    @property
    def decode_errors(self) -> int:
        return self.handler_errors + sum(ch.decode_errors for ch in self.channels)

    # --- incoming ---------------------------------------------------------------------------------

    def handle(self, msg, channel: Channel) -> None:
        """Answer one decoded message that arrived on ``channel``. A handler that fails on hostile
        input is counted (SYS_STATUS.errors_comm) and shown on the console, never raised."""
        msg_type = msg.get_type()
        handler = self._handlers.get(msg_type)
        if handler is None or not self._for_us(msg):
            if handler is not None and msg_type in SETPOINT_TYPES:
                self._misaddressed_setpoint(msg)
            return
        try:
            handler(msg, channel)
        except Exception:  # noqa: BLE001 - malformed input must not stop the vehicle
            self.handler_errors += 1
            if self.handler_errors <= HANDLER_ERRORS_PRINTED:
                self.console(f"error handling {msg_type}: {traceback.format_exc(limit=3)}")
        self._sync()

    def after_step(self) -> None:
        """After each advance of the core: vehicle logic, then the telemetry due on each channel."""
        self.vehicle.update(self.time_s, self._out)
        for text in self.params.switch_kernel():   # kernel_switch: a change that waited for its compiled core
            self.statustext(mavlink.MAV_SEVERITY_INFO, text)
        self.missions.tick()
        self.logs.tick()
        self._watch_actuators_and_signing()
        self._check_fence()
        self._sync()
        self._check_link_health()
        self._send_telemetry()

    def after_quiet_step(self) -> None:
        """After an advance in which the fleet's checks found nothing for this vehicle to do (its battery
        integrated with theirs: ``flight.fleet_logic``): only the telemetry due."""
        self._send_telemetry()

    def next_due_s(self) -> float:
        """When the next telemetry message is due on some channel that someone listens to (a request may
        have moved it closer); a link nobody listens to does not wake the logic (its schedule waits)."""
        due = math.inf
        for ch in self.channels:
            if ch.active and ch.schedule.next_due_s < due:
                due = ch.schedule.next_due_s
        return due

    @property
    def at_rest(self) -> bool:
        """The vehicle at rest (``Vehicle.at_rest``), no mission transfer to time out, no log download going on,
        no timer of an injected failure running and no parameter waiting for its kernel (what those say must
        leave within LOGIC_PERIOD_S of its time, not of the next telemetry message)."""
        return (self.vehicle.at_rest and self.missions.transfer.idle and self.logs.idle and not self.failures.timing
                and not self.params.deferred)

    def next_logic_s(self, now_s: float, woken: bool = False) -> float:
        """When ``after_step`` must run next, after it ran at ``now_s`` (the OUT row's time), or after a
        packet was handled (``woken``): when the next telemetry message is due, and at the latest
        streams.LOGIC_PERIOD_S on while anything of the logic moves (timers, modes, the land detector)
        and once after a packet (what it changed is seen, said and streamed in that period); at rest,
        streams.REST_PERIOD_S on."""
        floor_s = streams.LOGIC_PERIOD_S if woken or not self.at_rest else streams.REST_PERIOD_S
        return min(now_s + floor_s, self.next_due_s())

    def statustext(self, severity: int, text: str) -> None:
        """Tell every channel and the console. Less severe than CRITICAL, a text said within TEXT_REPEAT_S
        before, or beyond TEXT_BURST texts in TEXT_REPEAT_S, is held back and counted (``texts_held``):
        a flood of bad commands must not become a flood of STATUSTEXTs."""
        if severity > mavlink.MAV_SEVERITY_CRITICAL and self._texts.allow(text, self.time_s) is None:
            self.texts_held += 1
            return
        self._statustext_id = self._statustext_id % messages.UINT16_MAX + 1
        for msg in messages.statustexts(severity, text, self._statustext_id):
            self.broadcast(msg)
        self.console(text)

    def _for_us(self, msg) -> bool:
        system_id = self.system_id
        if msg.get_srcSystem() == system_id and msg.get_srcComponent() == AUTOPILOT:
            return False  # our own packets coming back
        return (getattr(msg, "target_system", BROADCAST) in (BROADCAST, system_id)
                and getattr(msg, "target_component", BROADCAST) in (BROADCAST, AUTOPILOT))

    def _sync(self) -> None:
        """Mirror the vehicle into the core (armed flag) and its events onto the channels."""
        self._row[ROW.armed] = 1.0 if self.vehicle.armed else 0.0
        if self.vehicle.events:
            events, self.vehicle.events = self.vehicle.events, []
            for e in events:
                self.statustext(e.severity, e.text)

    # --- failsafes, actuators, signing (flight/failsafes.py, flight/actuators.py, mavlink/signing.py) ------

    def _on_heartbeat(self, msg, ch: Channel) -> None:
        if msg.type == mavlink.MAV_TYPE_GCS:
            self.vehicle.failsafes.gcs_heartbeat(self.time_s)

    def _on_setup_signing(self, msg, ch: Channel) -> None:
        self.statustext(mavlink.MAV_SEVERITY_WARNING,
                        "SETUP_SIGNING ignored: the vehicle's key is set by tiltsitl serve --signing-key FILE")

    _controller_fault_said = False   # the user controller's NaN/inf has been said (a reset clears the fault)

    def _watch_actuators_and_signing(self) -> None:
        for e in self.actuators.update(self.time_s, self._out, int(self.params.get("SIM_MOT_FAIL"))):
            self.statustext(e.severity, e.text)
        fault = self.fleet.c[0, CTRL.ctl_fault] != 0.0   # the core stopped the motors (control/user.py)
        if fault and not self._controller_fault_said:
            self.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Controller NaN/inf at "
                            f"{self.fleet.c[0, CTRL.ctl_fault_s]:.3f} s: motors stopped")
        self._controller_fault_said = fault
        for e in self.failures.update(self.time_s):
            self.statustext(e.severity, e.text)
        for e in self.vehicle.fly_on.update(self.time_s, self._out, self.failures):
            self.statustext(e.severity, e.text)
        text = self.signing.report(self.time_s) if self.signing is not None else None
        if text:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, text)

    def _cmd_inject_failure(self, p: list, msg, ch: Channel) -> Reply:
        answer = self.failures.inject(p, self._out)
        self.statustext(answer.severity, answer.text)
        return answer.result, []

    # --- commands -----------------------------------------------------------------------------------

    def _on_command_long(self, msg, ch: Channel) -> None:
        self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                                    msg.param7], msg, ch)

    def _on_command_int(self, msg, ch: Channel) -> None:
        self._command(msg.command, [msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                                    msg.z], msg, ch)

    def _command(self, command: int, params: list, msg, ch: Channel) -> None:
        handler = self._commands.get(command)
        result, followups = (mavlink.MAV_RESULT_UNSUPPORTED, []) if handler is None else handler(params, msg, ch)
        # the reset's and the lockstep clock's ACK: result_param2 the time_boot_ms of the command
        extra = round(self.time_s * 1000.0) if command in (RESET_POSE_COMMAND, wire.LOCKSTEP_COMMAND) else 0
        ch.send(messages.command_ack(command, result, msg, extra))
        for m in followups:
            try:
                ch.send(m)
            except (struct.error, ValueError, OverflowError):  # a state no message can carry (NaN, far away)
                self._telemetry_failed(m.get_type())

    def run_command(self, command: int, params: list) -> int:
        """A command the vehicle gives itself (a mission item reached, as PX4's navigator publishes one), run
        as the same command from the wire would be: its MAV_RESULT."""
        handler = self._commands.get(command)
        return mavlink.MAV_RESULT_UNSUPPORTED if handler is None else handler(params, None, None)[0]

    def _cmd_arm_disarm(self, p: list, msg, ch: Channel) -> Reply:
        force = p[1] == FORCE_MAGIC
        if p[0] == ARM:
            return self.vehicle.arm(self.time_s, force), []
        if p[0] == DISARM:
            return self.vehicle.disarm(self.time_s, force), []
        self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Arm/disarm: param1 must be 1 or 0, not {p[0]}")
        return mavlink.MAV_RESULT_DENIED, []

    def _cmd_set_mode(self, p: list, msg, ch: Channel) -> Reply:
        base, main, sub = p[0], p[1], (0.0 if math.isnan(p[2]) else p[2])
        if not (is_whole(base) and int(base) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and is_whole(main)
                and is_whole(sub)):
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            "Set mode: only PX4 custom modes (base mode CUSTOM_MODE_ENABLED) are supported")
            return mavlink.MAV_RESULT_UNSUPPORTED, []
        return self.vehicle.set_mode(self.time_s, modes.custom_mode(int(main), int(sub))), []

    def _cmd_reset_pose(self, p: list, msg, ch: Channel) -> Reply:
        """RESET_POSE_COMMAND: the vehicle at rest at x, y, z (NED, m), roll, pitch, yaw (deg) = params 1-6
        (NaN: 0), observers and integrators fresh, the disturbance clock at zero: a flown run then starts
        as its headless twin does (``tilt-gcs fly``). time_boot_ms keeps running; the ACK's result_param2
        holds the time_boot_ms of the reset. Armed state and mode are kept (HOLD re-anchors at the pose)."""
        v = [0.0 if math.isnan(x) else float(x) for x in p[:6]]
        if not all(math.isfinite(x) for x in v) or v[2] > 0.0 or abs(v[4]) > 90.0:
            self.statustext(mavlink.MAV_SEVERITY_WARNING,
                            "Reset denied: needs finite x, y, z <= 0 m and pitch within 90 deg")
            return mavlink.MAV_RESULT_DENIED, []
        refusal = geofence.position_refusal(v[:3], self.params)
        if refusal is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"Reset denied: {refusal}")
            return mavlink.MAV_RESULT_DENIED, []
        quat = m3.quat_from_euler(*(math.radians(a) for a in v[3:6]))
        self.fleet.x[0], self.fleet.c[0] = core.initial_state(tuple(v[:3]), quat)
        # the estimate is for the step about to run (initial_state's is step 0, the start's): else a reset
        # within the sensor model's delay of the start is corrected by the fixes taken before it
        self.fleet.c[0][CTRL.est_step] = round(self.time_s * self._row[ROW.CTL_RATE_HZ])
        self._row[ROW.dist_t0_s] = self.time_s
        x = self.fleet.x[0]
        for name in ("pos_ned_m", "vel_ned_m_s", "quat", "omega_frd_rad_s"):  # telemetry shows the new pose at once
            self._out[OUT[name]] = x[STATE[name]]
        self.vehicle.reanchor(self.time_s)
        for channel in self.channels:
            channel.schedule.restart(self.time_s)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_takeoff(self, p: list, msg, ch: Channel) -> Reply:
        alt_amsl_m = p[6]
        altitude_m = None if math.isnan(alt_amsl_m) else alt_amsl_m - self.home.alt_m
        refusal = geofence.takeoff_refusal(self.params.get("MIS_TAKEOFF_ALT") if altitude_m is None else altitude_m,
                                           self.params)
        if refusal is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, refusal)
            return mavlink.MAV_RESULT_DENIED, []
        return self.vehicle.takeoff(self.time_s, altitude_m), []

    def _cmd_request_message(self, p: list, msg, ch: Channel) -> Reply:
        return self._request(int(p[0]) if is_whole(p[0]) else -1)

    def _request(self, message_id: int) -> Reply:
        """A message by REQUEST_MESSAGE: what is not served (COMPONENT_METADATA 397, COMPONENT_INFORMATION
        395 among them) is UNSUPPORTED at once, so that QGroundControl does not wait for its timeout."""
        if message_id == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return mavlink.MAV_RESULT_ACCEPTED, [messages.autopilot_version(self.system_id)]
        if message_id == wire.ProtocolVersion.id:
            return mavlink.MAV_RESULT_ACCEPTED, [messages.protocol_version()]
        name = streams.NAME_OF.get(message_id)
        if name is None:
            return mavlink.MAV_RESULT_UNSUPPORTED, []
        return mavlink.MAV_RESULT_ACCEPTED, self._build(name)

    def _cmd_set_message_interval(self, p: list, msg, ch: Channel) -> Reply:
        name = streams.NAME_OF.get(int(p[0])) if is_whole(p[0]) else None
        interval_us = p[1]
        if name is None or not is_whole(interval_us) or interval_us < -1:
            return mavlink.MAV_RESULT_UNSUPPORTED if name is None else mavlink.MAV_RESULT_DENIED, []
        if interval_us == 0:
            ch.schedule.reset(name, self.time_s)
        else:
            ch.schedule.set_interval(name, None if interval_us == -1 else interval_us * 1e-6, self.time_s)
        return mavlink.MAV_RESULT_ACCEPTED, []

    def _cmd_get_message_interval(self, p: list, msg, ch: Channel) -> Reply:
        name = streams.NAME_OF.get(int(p[0])) if is_whole(p[0]) else None
        if name is None:
            return mavlink.MAV_RESULT_UNSUPPORTED, []
        return mavlink.MAV_RESULT_ACCEPTED, [messages.message_interval(int(p[0]), ch.schedule.interval_s[name])]

    # --- other requests -----------------------------------------------------------------------------

    def _on_set_mode(self, msg, ch: Channel) -> None:
        if msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.vehicle.set_mode(self.time_s, msg.custom_mode)

    def _on_request_data_stream(self, msg, ch: Channel) -> None:
        names = streams.DATA_STREAMS.get(msg.req_stream_id, ())
        interval_s = 1.0 / msg.req_message_rate if msg.start_stop and msg.req_message_rate > 0 else None
        for name in names:
            ch.schedule.set_interval(name, interval_s, self.time_s)

    def _on_ping(self, msg, ch: Channel) -> None:
        if msg.target_system == BROADCAST and msg.target_component == BROADCAST:  # a request, not an answer
            ch.send(messages.pong(msg))

    def _on_timesync(self, msg, ch: Channel) -> None:
        if msg.tc1 == 0:  # a request
            ch.send(messages.timesync_reply(msg, round(self.time_s * 1e9)))

    def _on_ftp(self, msg, ch: Channel) -> None:
        """MAVFTP: one server per link, as PX4 has one per MAVLink instance (``ftp``)."""
        server = self._ftp.get(ch.name)
        if server is None:
            server = self._ftp[ch.name] = FtpServer(lambda with_defaults: param_protocol.packed(self.params,
                                                                                                with_defaults))
        for payload in server.handle(bytes(msg.payload)):
            ch.send(messages.ftp_reply(payload, msg))

    # --- setpoints ------------------------------------------------------------------------------------

    def _on_position_target(self, msg, ch: Channel) -> None:
        self._setpoint(self.vehicle.receive_position_target, msg)

    def _on_global_position_target(self, msg, ch: Channel) -> None:
        """As the LOCAL_NED target it names, its place turned into local NED about home."""
        self._setpoint(lambda m, t: self.vehicle.receive_position_target(global_as_local(m, self.home), t), msg)

    def _on_extension(self, msg, ch: Channel) -> None:
        """V2_EXTENSION: the exact setpoint (float64 SETPOINT row) of ``wire.exact_setpoint``; others ignored."""
        if wire.is_exact_setpoint(msg):
            self._setpoint(lambda m, t: self.vehicle.receive_exact_setpoint(wire.exact_setpoint_of(m)[1], t), msg)

    def _cmd_lockstep(self, p: list, msg, ch: Channel) -> Reply:
        """wire.LOCKSTEP_COMMAND: take or give back the lockstep clock (serve --lockstep; lockstep.Gate)."""
        if self.lockstep is None or msg is None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, "Lockstep: off (start tiltsitl serve with --lockstep)")
            return mavlink.MAV_RESULT_UNSUPPORTED, []
        result, text = self.lockstep.request(p, lockstep_holder(msg, ch), self.time_s)
        self.statustext(mavlink.MAV_SEVERITY_INFO if result == mavlink.MAV_RESULT_ACCEPTED
                        else mavlink.MAV_SEVERITY_WARNING, text)
        return result, []

    def _on_manual_control(self, msg, ch: Channel) -> None:
        if msg.target in (BROADCAST, self.system_id):   # its target field is ``target``, not target_system
            self._setpoint(self.vehicle.sticks.receive, msg)

    def _on_attitude_target(self, msg, ch: Channel) -> None:
        self._setpoint(self.vehicle.receive_attitude_target, msg)

    def _on_follow_target(self, msg, ch: Channel) -> None:
        """The target of AUTO.FOLLOW_TARGET (flight/follow_target.py); refused like a bad setpoint."""
        self._setpoint(lambda m, t: self.vehicle.follow.receive(m, self.home, t), msg)

    def _setpoint(self, receive, msg) -> None:
        try:
            receive(msg, self.time_s)
        except SetpointError as e:
            self._reject(msg, e)

    def _misaddressed_setpoint(self, msg) -> None:
        """A setpoint for another system: refused aloud (the operator meant to move something); one for
        another component of ours, or our own coming back, is not ours and passes silently."""
        target = msg.target_system
        if target not in (BROADCAST, self.system_id) and msg.get_srcSystem() != self.system_id:
            self._reject(msg, SetpointError(f"target_system {target} is not this vehicle ({self.system_id})",
                                            "target_system"))

    def _reject(self, msg, e: SetpointError) -> None:
        """A refused setpoint: the last good one stays in force; a STATUSTEXT names the field, at most
        one per message and field every SETPOINT_WARN_PERIOD_S (saying how many were held back)."""
        self.rejected_setpoints += 1
        held = self._rejections.allow((msg.get_type(), e.field), self.time_s)
        if held is not None:
            more = f" (+{held} like it)" if held else ""
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"{msg.get_type()} rejected: {e}{more}")

    # --- geofence and link health -------------------------------------------------------------------

    def _check_fence(self) -> None:
        """The vehicle itself beyond the geofence: GF_ACTION, said once per breach."""
        v = self.vehicle
        flying = v.armed and not v.landed
        breach = self._fence.update(v.pos_ned_m, self.params, flying=flying)
        zone = self._zones.update(v.pos_ned_m, v.auto.zones) if flying else None   # the uploaded fence
        if breach is None and zone is not None:
            action = int(self.params.get("GF_ACTION"))
            breach = action, f"Geofence breached: {zone}: {geofence.ACTION_NAMES[action]}"
        if breach is not None and breach[0] != geofence.NONE:
            action, text = breach
            self.statustext(geofence.SEVERITY, text)
            geofence.act(action, v, self.time_s)

    def _check_link_health(self) -> None:
        """Sample the bad-packet totals (SYS_STATUS drop_rate_comm); a console summary now and then."""
        t = self.time_s
        if not self.link_health.due(t):
            return
        good = sum(ch.good_packets for ch in self.channels)
        by_kind: dict[str, int] = {}
        for ch in self.channels:
            for kind, n in ch.errors_by_kind.items():
                by_kind[kind] = by_kind.get(kind, 0) + n
        if self.handler_errors:
            by_kind[checks.HANDLER_ERROR] = self.handler_errors
        summary = self.link_health.sample(t, good, self.decode_errors, by_kind, self.rejected_setpoints,
                                          self.texts_held)
        if summary:
            self.console(summary)

    # --- parameters -----------------------------------------------------------------------------------

    def _on_param_request_list(self, msg, ch: Channel) -> None:
        for m in param_protocol.param_list(self.params):
            ch.send(m)

    def _on_param_request_read(self, msg, ch: Channel) -> None:
        if msg.param_index < 0 and param_protocol.is_hash_check(msg):
            ch.send(param_protocol.hash_check(self.params))
            return
        try:
            name = param_protocol.requested_name(self.params, msg)
        except param_protocol.ParamError as e:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, f"param read refused: {e}")
            ch.send(param_protocol.does_not_exist(msg, param_protocol.param_id(msg), msg.param_index))
            return
        ch.send(param_protocol.param_value(self.params, name))

    def _on_param_ext_set(self, msg, ch: Channel) -> None:
        """PARAM_EXT_SET, REAL64 only (wire.param_ext_set): a value without float32 rounding; PARAM_EXT_ACK."""
        ack, name, refusal = param_protocol.apply_ext_set(self.params, msg)
        if refusal is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, refusal)
        ch.send(ack)
        if name is not None:
            for c in self.channels:
                c.packer.system_id = self.system_id
            self.broadcast(param_protocol.param_value(self.params, name))

    def _on_param_set(self, msg, ch: Channel) -> None:
        if param_protocol.is_hash_check(msg):   # PX4: QGroundControl's cache is current, stop the list; ours is sent
            return
        name, refusal = param_protocol.apply_set(self.params, msg)
        if refusal is not None:
            self.statustext(mavlink.MAV_SEVERITY_WARNING, refusal)
            if name is not None:
                ch.send(param_protocol.param_value(self.params, name))
            elif param_protocol.param_id(msg).upper() not in BY_NAME:
                ch.send(param_protocol.does_not_exist(msg, param_protocol.param_id(msg)))
            return
        for c in self.channels:
            c.packer.system_id = self.system_id
        self.broadcast(param_protocol.param_value(self.params, name))

    # --- telemetry ------------------------------------------------------------------------------------

    def broadcast(self, msg) -> None:
        for ch in self.channels:
            ch.send(msg)

    def _stream_context(self) -> telemetry.StreamContext:
        v = self.vehicle
        return telemetry.StreamContext(self.home, self._motor_max_rad_s, self._gravity_m_s2, v.armed, v.mode,
                                       v.system_status, {**self._status_values(), **self.gnss_values()})

    def stream_now(self, name: str) -> list:
        """Stream ``name``'s messages of the OUT row now (the lockstep clock's wall-clock HEARTBEAT)."""
        return self._build(name)

    def _build(self, name: str) -> list:
        """Stream ``name``'s messages of the OUT row now (one asked by REQUEST_MESSAGE)."""
        t = float(self._out[OUT.time_s])
        return telemetry.stream_messages(name, self._out, round(t * 1e3), round(t * 1e6), self._stream_context(),
                                         BATCHED)

    def _send_telemetry(self) -> None:
        t = float(self._out[OUT.time_s])  # the time of the state being sent (the last step's start)
        jobs = self._row_jobs
        row = len(self._rows)
        for ch in self.channels:
            if not ch.active:   # nobody there: its schedule waits, and resumes in phase (Schedule.due)
                continue
            names = ch.schedule.due(t)
            if names:  # framed for every channel at once (batch_encoder)
                jobs.append((ch, batch_encoder.Job(ch.packer.mav, row, tuple(names))))
        if jobs and jobs[-1][1].row == row:  # a row was asked for at this step
            self._rows.append(self._out.copy())
        if not self.defer_rows:
            self.flush_rows()

    def take_rows(self) -> tuple[list, list[tuple[Channel, batch_encoder.Job]], batch_encoder.RowContext | None]:
        """The OUT rows and row jobs due since the last take, handed over (a swarm frames many
        vehicles' together), and how they are framed (None when there is nothing): this vehicle's home,
        and its state for the HEARTBEAT (rows are framed in the logic step that took them, so the state
        now is theirs); the status streams' values only when a job asks for one of them (they cost more
        than the rest), the payload outputs' alone when only ACTUATOR_OUTPUT_STATUS or SERVO_OUTPUT_RAW is."""
        rows, jobs = self._rows, self._row_jobs
        if not jobs:
            return rows, jobs, None
        self._rows, self._row_jobs = [], []
        v = self.vehicle
        asked = any(not STATUS_NAMES.isdisjoint(job.names) for _, job in jobs)
        payload = any(not PAYLOAD_NAMES.isdisjoint(job.names) for _, job in jobs)
        gnss = any(not GNSS_NAMES.isdisjoint(job.names) for _, job in jobs)
        values = {**(self._status_values() if asked else self.payload.values() if payload else {}),
                  **(self.gnss_values() if gnss else {})}
        context = batch_encoder.RowContext(self.home, self._motor_max_rad_s, self._gravity_m_s2, v.armed, v.mode,
                                           v.system_status, values)
        return rows, jobs, context

    def _status_values(self) -> dict:
        """What the status streams show now (``replies.STATUS_VALUES``, by name)."""
        return {"decode_errors": self.decode_errors, "drop_rate_comm": self.link_health.drop_rate_comm,
                "motor_outputs_healthy": self.actuators.healthy,
                "signing_dropped": self.signing.total_dropped if self.signing else 0,
                "unhealthy": self.failures.unhealthy,
                "landed_state": self.vehicle.landed_state, "start_unix_us": round(self.start_unix_s * 1e6),
                **self.missions.current_values(), **messages.battery_values(self.vehicle.battery.state),
                **self.payload.values()}

    def flush_rows(self) -> None:
        """The OUT-row streams due since the last flush, framed in one pass onto their channels."""
        rows, jobs, context = self.take_rows()
        if not jobs:
            return
        self.rows_sent(batch_encoder.pack(np.stack(rows), [job for _, job in jobs], context, BATCHED), jobs)

    def rows_sent(self, packed: batch_encoder.Packed, jobs: list[tuple[Channel, batch_encoder.Job]]) -> None:
        """Put the packets of ``jobs`` (framed as ``packed``) on their channels; count what failed."""
        for (ch, _), packets in zip(jobs, packed.packets):
            ch.pending.extend(packets)
        for name, n in packed.failed.items():
            self.telemetry_errors[name] = self.telemetry_errors.get(name, 0) + n
            if self.telemetry_errors[name] == n:
                self.console(f"cannot send {name}: a field beyond what the message can carry")

    def _telemetry_failed(self, name: str) -> None:
        """A telemetry message could not be built or packed: count it, say so once per message."""
        self.telemetry_errors[name] = self.telemetry_errors.get(name, 0) + 1
        if self.telemetry_errors[name] == 1:
            self.console(f"cannot send {name}: {traceback.format_exc(limit=2).strip().splitlines()[-1]}")

