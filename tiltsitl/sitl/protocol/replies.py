"""Messages of the vehicle that are not built from an OUT row: status, replies, acknowledgements.

(The OUT-row telemetry is ``tiltsitl.telemetry.messages``'s.) Pure functions: values in, pymavlink message out.
The status streams (SYS_STATUS, EXTENDED_SYS_STATE, SYSTEM_TIME, MISSION_CURRENT, BATTERY_STATUS) also as
vectorised fields (``STATUS_STREAMS``): the batch encoder frames them with the OUT-row streams, each row's vehicle
values in ``RowContext.values`` (``STATUS_VALUES``), so a swarm sends them for every vehicle in one pass.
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
INT16_MAX = 0x7FFF
BATTERY = mavlink.MAV_SYS_STATUS_SENSOR_BATTERY
# a BATTERY_STATUS voltage field holds at most this many mV; PX4 carries a larger total in the next fields
VOLTAGE_FIELD_MAX_MV = UINT16_MAX - 1
# battery.WARNING_* (none, low, critical, emergency) -> MAV_BATTERY_CHARGE_STATE (PX4's streams/BATTERY_STATUS.hpp)
CHARGE_STATES = np.array([mavlink.MAV_BATTERY_CHARGE_STATE_OK, mavlink.MAV_BATTERY_CHARGE_STATE_LOW,
                          mavlink.MAV_BATTERY_CHARGE_STATE_CRITICAL, mavlink.MAV_BATTERY_CHARGE_STATE_EMERGENCY])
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
                      signing_dropped=0, unhealthy=0, battery: dict | None = None) -> dict[str, np.ndarray]:
    """Every sensor present, enabled, healthy (MOTOR_OUTPUTS unhealthy while the actuators saturate or a
    motor has failed); the BATTERY bit and the battery fields while the simulated battery is on
    (``battery``: the ``BATTERY_VALUES`` of ``battery_values``; None or off: voltage and charge unknown, as
    PX4 sends them without a battery); errors_comm = packets that failed to decode, drop_rate_comm = their
    recent share (0.01 %); errors_count1 = packets dropped because they were not correctly signed
    (``signing``; they are among errors_comm too); ``unhealthy``: the MAV_SYS_STATUS_SENSOR_* bits of injected
    failures (``failures.Failures.unhealthy``), cleared from the health. Values scalars or (n,)."""
    each = (lambda v: np.broadcast_to(np.asarray(v, dtype=np.int64), (n,)))   # noqa: E731
    b = _battery_columns(n, battery)
    sensors = np.where(b["on"], SENSORS | BATTERY, SENSORS)
    health = np.where(np.asarray(motor_outputs_healthy, dtype=bool), sensors,
                      sensors & ~mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS) & ~np.asarray(unhealthy, dtype=np.int64)
    zero = each(0)
    return {"onboard_control_sensors_present": each(sensors), "onboard_control_sensors_enabled": each(sensors),
            "onboard_control_sensors_health": each(health), "load": zero,
            "voltage_battery": np.where(b["on"], np.minimum(b["mv"], UINT16_MAX), UINT16_MAX),
            "current_battery": b["ca"], "battery_remaining": b["pct"],
            "drop_rate_comm": each(np.minimum(drop_rate_comm, CENTI_PERCENT)),
            "errors_comm": each(np.minimum(decode_errors, UINT16_MAX)),
            "errors_count1": each(np.minimum(signing_dropped, UINT16_MAX)), "errors_count2": zero,
            "errors_count3": zero, "errors_count4": zero, "onboard_control_sensors_present_extended": zero,
            "onboard_control_sensors_enabled_extended": zero, "onboard_control_sensors_health_extended": zero}


# What a vehicle's battery shows (``battery_values``), by name in ``RowContext.values``: scalars, so that a swarm's
# vehicles make one column each. Unknown values are -1 (time remaining 0), as MAVLink has them.
BATTERY_VALUES = ("battery_on", "battery_v", "battery_a", "battery_mah", "battery_j", "battery_soc",
                  "battery_left_s", "battery_warning")


def battery_values(state) -> dict[str, float]:
    """A ``battery.BatteryState`` as BATTERY_VALUES (unknown: -1)."""
    known = (lambda v: -1.0 if v is None else float(v))   # noqa: E731
    return {"battery_on": float(state.enabled), "battery_v": float(state.voltage_v),
            "battery_a": known(state.current_a), "battery_mah": known(state.consumed_mah),
            "battery_j": known(state.energy_j), "battery_soc": float(state.soc),
            "battery_left_s": known(state.time_remaining_s), "battery_warning": float(state.warning)}


def _battery_columns(n: int, values: dict | None) -> dict[str, np.ndarray]:
    """The battery's values in MAVLink's units, (n,) each: on, mV, cA, mAh, hJ, % and s (unknown: -1, 0 s).
    ``values`` without them (or None): the battery off."""
    values = values or {}   # a context without the battery's values: no battery
    col = (lambda name, unknown=-1.0:   # noqa: E731
           np.broadcast_to(np.asarray(values.get(name, unknown), dtype=float), (n,)))
    on = col("battery_on", 0.0) > 0.5
    known = (lambda v, scale: np.where((v >= 0.0) & on, np.rint(v * scale), -1).astype(np.int64))   # noqa: E731
    left = col("battery_left_s")
    return {"on": on, "mv": np.rint(col("battery_v", 0.0) * 1e3).astype(np.int64),
            "ca": np.clip(known(col("battery_a"), 100.0), -1, INT16_MAX),
            "mah": known(col("battery_mah"), 1.0), "hj": known(col("battery_j"), 1e-2),
            "pct": np.where(on, np.rint(col("battery_soc", 0.0) * 100.0), -1).astype(np.int64),
            # PX4: max(int(time_remaining_s), 1) when known, 0 when not
            "left": np.where(on & (left >= 0.0), np.maximum(np.floor(np.minimum(left, 2**31 - 1)), 1),
                             0).astype(np.int64),
            "warning": np.clip(col("battery_warning", 0.0), 0, len(CHARGE_STATES) - 1).astype(np.int64)}


def battery_status_fields(n: int, values: dict | None) -> dict[str, np.ndarray]:
    """BATTERY_STATUS as PX4's streams/BATTERY_STATUS.hpp fills it for a battery without cell voltages (PX4
    SITL's): the total voltage in voltages[0] (in 65534 mV pieces over the next fields when larger), the rest
    UINT16_MAX, voltages_ext 0; current cA, consumed mAh, energy hJ (PX4 sends -1: unknown there), remaining
    % rounded, time remaining s (0: unknown), charge state from the warning, temperature INT16_MAX (none).
    The battery off: every value unknown, charge state UNDEFINED."""
    b = _battery_columns(n, values)
    slots = mavlink.MAVLink_battery_status_message.array_lengths[
        mavlink.MAVLink_battery_status_message.ordered_fieldnames.index("voltages")]
    full = (b["mv"] // VOLTAGE_FIELD_MAX_MV)[:, None]
    k = np.arange(slots)[None, :]
    volts = np.where(k < full, VOLTAGE_FIELD_MAX_MV, np.where(k == full, b["mv"][:, None] - full * VOLTAGE_FIELD_MAX_MV,
                                                               UINT16_MAX))
    volts = np.where(b["on"][:, None], volts, UINT16_MAX)
    each = (lambda v: np.full(n, v, dtype=np.int64))   # noqa: E731
    return {"id": each(0), "battery_function": each(mavlink.MAV_BATTERY_FUNCTION_ALL),
            "type": each(mavlink.MAV_BATTERY_TYPE_LIPO), "temperature": each(INT16_MAX), "voltages": volts,
            "current_battery": b["ca"], "current_consumed": b["mah"], "energy_consumed": b["hj"],
            "battery_remaining": b["pct"], "time_remaining": b["left"],
            "charge_state": np.where(b["on"], CHARGE_STATES[b["warning"]], mavlink.MAV_BATTERY_CHARGE_STATE_UNDEFINED),
            "voltages_ext": np.zeros((n, 4), dtype=np.int64), "mode": each(mavlink.MAV_BATTERY_MODE_UNKNOWN),
            "fault_bitmask": each(0)}


def extended_sys_state_fields(n: int, landed_state) -> dict[str, np.ndarray]:
    return {"vtol_state": np.full(n, mavlink.MAV_VTOL_STATE_UNDEFINED),
            "landed_state": np.broadcast_to(np.asarray(landed_state, dtype=np.int64), (n,))}


def system_time_fields(n: int, time_unix_usec, time_boot_ms) -> dict[str, np.ndarray]:
    return {"time_unix_usec": np.broadcast_to(np.asarray(time_unix_usec, dtype=np.int64), (n,)),
            "time_boot_ms": np.broadcast_to(np.asarray(time_boot_ms, dtype=np.int64), (n,))}


# What the status streams read from ``RowContext.values`` (each row's vehicle: ``Autopilot.take_rows``).
STATUS_VALUES = ("decode_errors", "drop_rate_comm", "motor_outputs_healthy", "signing_dropped", "unhealthy",
                 "landed_state", "start_unix_us",
                 *wire.MissionCurrent.ordered_fieldnames,   # MISSION_CURRENT's: by its field names
                 *BATTERY_VALUES)
# The status streams as the batch encoder frames them, after the OUT-row streams
STATUS_STREAMS: dict[str, telemetry.StreamSpec] = {
    "SYS_STATUS": telemetry.StreamSpec(mavlink.MAVLink_sys_status_message, lambda r, ms, us, c: sys_status_fields(
        len(r), c.values["decode_errors"], c.values["drop_rate_comm"], c.values["motor_outputs_healthy"],
        c.values["signing_dropped"], c.values["unhealthy"], c.values)),
    "EXTENDED_SYS_STATE": telemetry.StreamSpec(mavlink.MAVLink_extended_sys_state_message,
                                               lambda r, ms, us, c: extended_sys_state_fields(
                                                   len(r), c.values["landed_state"])),
    "SYSTEM_TIME": telemetry.StreamSpec(mavlink.MAVLink_system_time_message, lambda r, ms, us, c: system_time_fields(
        len(r), np.asarray(c.values["start_unix_us"], dtype=np.int64) + us, ms)),
    "MISSION_CURRENT": telemetry.StreamSpec(wire.MissionCurrent, lambda r, ms, us, c: {
        name: np.broadcast_to(np.asarray(c.values[name], dtype=np.int64), (len(r),))
        for name in wire.MissionCurrent.ordered_fieldnames}),
    "BATTERY_STATUS": telemetry.StreamSpec(mavlink.MAVLink_battery_status_message,
                                           lambda r, ms, us, c: battery_status_fields(len(r), c.values)),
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
