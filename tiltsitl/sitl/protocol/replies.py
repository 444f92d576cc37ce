"""Messages of the vehicle that are not built from an OUT row: status, replies, acknowledgements.

(The OUT-row telemetry is ``tiltsitl.telemetry.messages``'s.) Pure functions: values in, pymavlink message out.
"""

from __future__ import annotations

import re

from pymavlink.dialects.v20 import common as mavlink

from tiltsitl import __version__
from tiltsitl.mavlink.wire import STATUSTEXT_CHARS
from tiltsitl.sitl.protocol.health import CENTI_PERCENT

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
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
                # QGroundControl speaks the INT mission messages only to a vehicle that says it has them
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
                | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY)

# MAVFTP (FILE_TRANSFER_PROTOCOL payload): header fields and the answer to every request
FTP_SEQ, FTP_SESSION, FTP_OPCODE, FTP_SIZE, FTP_REQ_OPCODE = slice(0, 2), 2, 3, 4, 5
FTP_DATA = 12
FTP_PAYLOAD_BYTES = 251
FTP_OPCODE_ACK, FTP_OPCODE_NAK = 128, 129
FTP_ERR_UNKNOWN_COMMAND = 7   # MAVFTP error codes: 7 UnknownCommand


def flight_sw_version(version: str = __version__) -> int:
    """PX4's packing of a version into AUTOPILOT_VERSION: major << 24 | minor << 16 | patch << 8 | type."""
    major, minor, patch = ([int(n) for n in re.findall(r"\d+", version.split("+")[0])] + [0, 0, 0])[:3]
    return major << 24 | minor << 16 | patch << 8 | FIRMWARE_TYPE_DEV


def sys_status(decode_errors: int, drop_rate_comm: int = 0, *, motor_outputs_healthy: bool = True,
               signing_dropped: int = 0) -> mavlink.MAVLink_sys_status_message:
    """Every sensor present, enabled, healthy (MOTOR_OUTPUTS unhealthy while the actuators saturate or a
    motor has failed); no battery model (voltage and charge unknown); errors_comm = packets that failed
    to decode, drop_rate_comm = their recent share (0.01 %); errors_count1 = packets dropped because
    they were not correctly signed (``signing``; they are among errors_comm too)."""
    health = SENSORS if motor_outputs_healthy else SENSORS & ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    return mavlink.MAVLink_sys_status_message(
        SENSORS, SENSORS, health, 0, UINT16_MAX, -1, -1, min(drop_rate_comm, CENTI_PERCENT),
        min(decode_errors, UINT16_MAX), min(signing_dropped, UINT16_MAX), 0, 0, 0)


def extended_sys_state(landed_state: int) -> mavlink.MAVLink_extended_sys_state_message:
    return mavlink.MAVLink_extended_sys_state_message(mavlink.MAV_VTOL_STATE_UNDEFINED, landed_state)


def system_time(time_unix_usec: int, time_boot_ms: int) -> mavlink.MAVLink_system_time_message:
    return mavlink.MAVLink_system_time_message(time_unix_usec, time_boot_ms)


def autopilot_version(system_id: int) -> mavlink.MAVLink_autopilot_version_message:
    no_hash = [0] * 8
    return mavlink.MAVLink_autopilot_version_message(
        CAPABILITIES, flight_sw_version(), 0, 0, 0, no_hash, no_hash, no_hash, 0, 0, system_id, [0] * 18)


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


def ftp_nak(request) -> mavlink.MAVLink_file_transfer_protocol_message | None:
    """A NAK (unknown command) for a MAVFTP request; None for an ACK/NAK, which needs no answer."""
    req = bytes(request.payload)
    if len(req) < FTP_DATA or req[FTP_OPCODE] in (FTP_OPCODE_ACK, FTP_OPCODE_NAK):
        return None
    out = bytearray(FTP_PAYLOAD_BYTES)
    seq = (int.from_bytes(req[FTP_SEQ], "little") + 1) & UINT16_MAX
    out[FTP_SEQ] = seq.to_bytes(2, "little")
    out[FTP_SESSION] = req[FTP_SESSION]
    out[FTP_OPCODE] = FTP_OPCODE_NAK
    out[FTP_SIZE] = 1
    out[FTP_REQ_OPCODE] = req[FTP_OPCODE]
    out[FTP_DATA] = FTP_ERR_UNKNOWN_COMMAND
    return mavlink.MAVLink_file_transfer_protocol_message(0, request.get_srcSystem(), request.get_srcComponent(),
                                                         list(out))


def message_interval(message_id: int, interval_s: float | None) -> mavlink.MAVLink_message_interval_message:
    """interval_us = -1 when the message is off."""
    return mavlink.MAVLink_message_interval_message(message_id, -1 if interval_s is None else round(interval_s * 1e6))
