"""Messages of the vehicle that are not built from an OUT row: status, replies, acknowledgements.

(The OUT-row telemetry is ``tiltsitl.telemetry.messages``'s.) Pure functions: values in, pymavlink message out.
The status streams (SYS_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME, MISSION_CURRENT) also as vectorised fields
(``STATUS_STREAMS``): the batch encoder frames them with the OUT-row streams, each row's vehicle values
in ``RowContext.values`` (``STATUS_VALUES``), so a swarm sends them for every vehicle in one pass.
"""

from __future__ import annotations

import re

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import __version__
from tiltsitl.mavlink import wire
from tiltsitl.mavlink.wire import STATUSTEXT_CHARS
from tiltsitl.sitl.protocol.health import CENTI_PERCENT
from tiltsitl.telemetry import messages as telemetry

UINT16_MAX = 0xFFFF
FIRMWARE_TYPE_DEV = mavlink.FIRMWARE_VERSION_TYPE_DEV

# What the simulated vehicle has, all enabled and healthy; the geofence bit too, else MAVProxy
# reports a fence breach. PREARM_CHECK healthy tells MAVSDK the vehicle is armable.
SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | mavlink.MAV_SYS_STATUS_SENSOR_3D_MAG | mavlink.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | mavlink.MAV_SYS_STATUS_SENSOR_GPS | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | mavlink.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | mavlink.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL | mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | mavlink.MAV_SYS_STATUS_GEOFENCE
           | mavlink.MAV_SYS_STATUS_AHRS | mavlink.MAV_SYS_STATUS_PREARM_CHECK)

CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE   # as PX4: INT32 values bytewise
                # QGroundControl speaks the INT mission messages only to a vehicle that says it has them
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)

def flight_sw_version(version: str = __version__) -> int:
    """PX4's packing of a version into AUTOPILOT_VERSION: major << 24 | minor << 16 | patch << 8 | type."""
    major, minor, patch = ([int(n) for n in re.findall(r"\d+", version.split("+")[0])] + [0, 0, 0])[:3]
    return major << 24 | minor << 16 | patch << 8 | FIRMWARE_TYPE_DEV


def sys_status_fields(n: int, decode_errors, drop_rate_comm=0, motor_outputs_healthy=True,
                      signing_dropped=0) -> dict[str, np.ndarray]:
    """Every sensor present, enabled, healthy (MOTOR_OUTPUTS unhealthy while the actuators saturate or a
    motor has failed); no battery model (voltage and charge unknown); errors_comm = packets that failed
    to decode, drop_rate_comm = their recent share (0.01 %); errors_count1 = packets dropped because
    they were not correctly signed (``signing``; they are among errors_comm too). Values scalars or (n,)."""
    each = (lambda v: np.broadcast_to(np.asarray(v, dtype=np.int64), (n,)))   # noqa: E731
    health = np.where(np.asarray(motor_outputs_healthy, dtype=bool), SENSORS,
                      SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS)
    zero = each(0)
    return {"onboard_control_sensors_present": each(SENSORS), "onboard_control_sensors_enabled": each(SENSORS),
            "onboard_control_sensors_health": each(health), "load": zero, "voltage_battery": each(UINT16_MAX),
            "current_battery": each(-1), "battery_remaining": each(-1),
            "drop_rate_comm": each(np.minimum(drop_rate_comm, CENTI_PERCENT)),
            "errors_comm": each(np.minimum(decode_errors, UINT16_MAX)),
            "errors_count1": each(np.minimum(signing_dropped, UINT16_MAX)), "errors_count2": zero,
            "errors_count3": zero, "errors_count4": zero, "onboard_control_sensors_present_extended": zero,
            "onboard_control_sensors_enabled_extended": zero, "onboard_control_sensors_health_extended": zero}


def extended_sys_state_fields(n: int, landed_state) -> dict[str, np.ndarray]:
    return {"vtol_state": np.full(n, mavlink.MAV_VTOL_STATE_UNDEFINED),
            "landed_state": np.broadcast_to(np.asarray(landed_state, dtype=np.int64), (n,))}


def system_time_fields(n: int, time_unix_usec, time_boot_ms) -> dict[str, np.ndarray]:
    return {"time_unix_usec": np.broadcast_to(np.asarray(time_unix_usec, dtype=np.int64), (n,)),
            "time_boot_ms": np.broadcast_to(np.asarray(time_boot_ms, dtype=np.int64), (n,))}


# What the status streams read from ``RowContext.values`` (each row's vehicle: ``Autopilot.take_rows``).
STATUS_VALUES = ("decode_errors", "drop_rate_comm", "motor_outputs_healthy", "signing_dropped", "landed_state",
                 "start_unix_us", *wire.MissionCurrent.ordered_fieldnames)   # MISSION_CURRENT's: by its field names
# The status streams as the batch encoder frames them, after the OUT-row streams
STATUS_STREAMS: dict[str, telemetry.StreamSpec] = {
    "SYS_STATUS": telemetry.StreamSpec(mavlink.MAVLink_sys_status_message, lambda r, ms, us, c: sys_status_fields(
        len(r), c.values["decode_errors"], c.values["drop_rate_comm"], c.values["motor_outputs_healthy"],
        c.values["signing_dropped"])),
    "EXTENDED_SYS_STATE": telemetry.StreamSpec(mavlink.MAVLink_extended_sys_state_message,
                                               lambda r, ms, us, c: extended_sys_state_fields(
                                                   len(r), c.values["landed_state"])),
    "SYSTEM_TIME": telemetry.StreamSpec(mavlink.MAVLink_system_time_message, lambda r, ms, us, c: system_time_fields(
        len(r), np.asarray(c.values["start_unix_us"], dtype=np.int64) + us, ms)),
    "MISSION_CURRENT": telemetry.StreamSpec(wire.MissionCurrent, lambda r, ms, us, c: {
        name: np.broadcast_to(np.asarray(c.values[name], dtype=np.int64), (len(r),))
        for name in wire.MissionCurrent.ordered_fieldnames}),
}
BATCHED_STREAMS: dict[str, telemetry.StreamSpec] = {**telemetry.STREAMS, **STATUS_STREAMS}


def autopilot_version(system_id: int) -> mavlink.MAVLink_autopilot_version_message:
    no_hash = [0] * 8
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw_version(), 0, 0, 0, no_hash, no_hash, no_hash, 0, 0, system_id, [0] * 18)


MAVLINK_VERSIONS = (200, 100, 200)   # PROTOCOL_VERSION's version, min_version, max_version (x 100)


def protocol_version() -> wire.ProtocolVersion:
    """PX4's PROTOCOL_VERSION (src/modules/mavlink/mavlink_main.cpp, send_protocol_version): MAVLink 2 spoken,
    1 to 2 understood; no git hashes of the definitions or library to give (zeros). QGroundControl falls back
    to MAVLink 1 without it (InitialConnectStateMachine::_protocolVersionRequestMessageHandler)."""
    return wire.ProtocolVersion(*MAVLINK_VERSIONS)


def command_ack(command: int, result: int, sender, result_param2: int = 0) -> mavlink.MAVLink_command_ack_message:
    """COMMAND_ACK addressed to the sender of the command (``result_param2``: a command's extra answer)."""
    return mavlink.MAVLink_command_ack_message(command, result, 0, result_param2, sender.get_srcSystem(),
                                               sender.get_srcComponent())


def statustexts(severity: int, text: str, chunk_id: int) -> list[mavlink.MAVLink_statustext_message]:
    """STATUSTEXT(s) carrying ``text``: one message when it fits, else chunks sharing ``chunk_id`` (1..65535)."""
    data = text.encode("utf-8", "replace")
    if len(data) <= STATUSTEXT_CHARS:
        return [mavlink.MAVLink_statustext_message(severity, data, 0, 0)]
    chunks = [data[i:i + STATUSTEXT_CHARS] for i in range(0, len(data), STATUSTEXT_CHARS)]
    return [mavlink.MAVLink_statustext_message(severity, c, chunk_id, k) for k, c in enumerate(chunks)]


def pong(ping) -> mavlink.MAVLink_ping_message:
    """The answer to a PING request: its time and sequence, addressed to the sender."""
    return mavlink.MAVLink_ping_message(ping.time_usec, ping.seq, ping.get_srcSystem(), ping.get_srcComponent())


def timesync_reply(request, time_ns: int) -> mavlink.MAVLink_timesync_message:
    """TIMESYNC answer: tc1 = our time (ns), ts1 = the request's."""
    return mavlink.MAVLink_timesync_message(time_ns, request.ts1)


def ftp_reply(payload: bytes, request) -> mavlink.MAVLink_file_transfer_protocol_message:
    """A MAVFTP answer (``ftp.FtpServer``'s payload) addressed to the sender of ``request``."""
    return mavlink.MAVLink_file_transfer_protocol_message(0, request.get_srcSystem(), request.get_srcComponent(),
                                                         list(payload))


def message_interval(message_id: int, interval_s: float | None) -> mavlink.MAVLink_message_interval_message:
    """interval_us = -1 when the message is off."""
    return mavlink.MAVLink_message_interval_message(message_id, -1 if interval_s is None else round(interval_s * 1e6))
