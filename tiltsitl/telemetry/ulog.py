"""Flight logs in PX4's ULog format (``.ulg``), which Flight Review, PlotJuggler and pyulog read.

The layout is the ULog File Format of PX4's dev guide (the reference reader is pyulog's ``core.py``):
a 16-byte header (magic, version, the log's start in us), the flag bits message first, then the
definitions (formats ``F``, info ``I``, parameters ``P`` and their defaults ``Q``), then the data section
(subscriptions ``A`` with a msg_id and a multi_id, logged data ``D``, logged strings ``L``, parameter
changes ``P`` as they happen, sync markers ``S``). Every message is a 3-byte header (uint16 size, uint8
type) and its payload, little-endian and packed.

* ``TOPICS``: what the vehicle logs, under PX4's topic and field names (msg/*.msg of PX4-Autopilot), in
  each topic's own frame and unit, from the core's output rows (``OUT``) and the vehicle state beside
  them (``STATUS``); tiltsitl's own topics are ``tiltsitl_*``. The table is in docs/files.md.
* ``encode_samples``: the logged data of many rows at once, as numpy structured arrays -> bytes (one
  vectorised pass, like the .tlog's ``encode_streams``), in time order.
* ``UlogWriter``: the file. It writes whole messages only; a write that fails (a full disk) cuts the
  file back to the end of the last complete flush, so it stays readable up to there (``UlogError``).
* ``write_headless``: the ULog of a whole headless run.
* ``scan``: walk a file's messages and say where it is cut short or damaged (the report tells it).
"""

from __future__ import annotations

import errno
import functools
import importlib.metadata
import os
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tiltsitl.base.geodesy import Home
from tiltsitl.base.layout import OUT, layout
from tiltsitl.base.params import BY_NAME, PARAMS
from tiltsitl.mavlink import modes
from tiltsitl.telemetry import messages as telemetry
from tiltsitl.telemetry.tlog import due_rows

MAGIC = b"ULog\x01\x12\x35"     # the header's first 7 bytes (dev guide: File Header)
FILE_VERSION = 1
HEADER_BYTES = 16               # magic, version, uint64 timestamp
MSG_HEADER_BYTES = 3            # uint16 msg_size, uint8 msg_type
FLAG_BITS_BYTES = 40            # compat_flags[8], incompat_flags[8], appended_offsets[3] (uint64)
SYNC_MAGIC = b"\x2F\x73\x13\x20\x25\x0C\xBB\x12"
MAX_MSG_BYTES = 65535           # msg_size is a uint16
TYPE = {name: ord(name) for name in "BFIMPQADLCSRO"}
FLUSH_INTERVAL_S = 0.5          # as the .tlog: a process killed outright loses at most this much of its log
LOG_RATE_HZ = telemetry.FAST_RATE_HZ          # the fast topics, at the .tlog's fast streams' rate
STATE_RATE_HZ = 5.0             # vehicle_status, vehicle_land_detected, battery_status (they change seldom)
INTEGER_PARAM, FLOAT_PARAM = "int32_t", "float"
DEFAULT_TYPE_SYSTEM = 1         # 'Q' default_types bit 0: the system-wide default (pyulog: DEFAULT_PARAMETERS)
LOG_LEVEL_ZERO = ord("0")       # 'L' log_level: the MAVLink severity as an ASCII digit (PX4 logger: '0' + level)

# numpy layouts of ULog's basic types (dev guide: Format Message); bool is one byte
NUMPY_TYPE = {"int8_t": "i1", "uint8_t": "u1", "int16_t": "<i2", "uint16_t": "<u2", "int32_t": "<i4",
              "uint32_t": "<u4", "int64_t": "<i8", "uint64_t": "<u8", "float": "<f4", "double": "<f8",
              "bool": "u1", "char": "S1"}

# PX4's vehicle_status.nav_state of each custom mode (PX4 msg/versioned/VehicleStatus.msg NAVIGATION_STATE_*)
NAV_STATE = {modes.MANUAL: 0, modes.ALTCTL: 1, modes.POSCTL: 2, modes.MISSION: 3, modes.HOLD: 4, modes.RTL: 5,
             modes.ACRO: 10, modes.OFFBOARD: 14, modes.STABILIZED: 15, modes.TAKEOFF: 17, modes.LAND: 18,
             modes.FOLLOW_TARGET: 19, modes.ORBIT: 21, modes.AUTO_READY: 4}
NAV_STATE_UNKNOWN = 31          # NAVIGATION_STATE_MAX
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
VEHICLE_TYPE_ROTARY_WING = 1

# The vehicle state logged beside each OUT row (the serve loop's, or a headless run's constant one).
STATUS = layout("STATUS",
    ("armed", 1),                    # 1 armed
    ("nav_state", 1),                # PX4 nav_state (NAV_STATE)
    ("landed", 1),                   # 1: the land detector says landed
    ("battery_voltage_v", 1),
    ("battery_current_a", 1),        # NaN: not measured
    ("battery_remaining", 1),        # 0..1
    ("battery_discharged_mah", 1),   # NaN: not measured
)


class UlogError(OSError):
    """A .ulg could not be created or written (the message names the file and the cause)."""


# --- the topics ------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Context:
    """What the topics need beside the rows: the airframe's limits, the vehicle's identity and options."""

    motor_max_rad_s: float
    tilt_min_rad: float
    tilt_max_rad: float
    max_thrust_n: float              # four vertical rotors at full speed: 4 kf n_max^2
    gravity_m_s2: float = telemetry.GRAVITY_M_S2
    system_id: int = 1
    component_id: int = 1
    battery: bool = False            # battery_status is logged (the serve loop's battery exists)
    sensors: bool = False            # sensor_combined is logged (SIM_SENS_PRESET > 0)
    home: Home = Home()

    @classmethod
    def of(cls, airframe, **options) -> "Context":
        return cls(airframe.motor_max_rad_s, airframe.tilt_min_rad, airframe.tilt_max_rad,
                   4.0 * airframe.kf_n_s2 * airframe.motor_max_rad_s ** 2, airframe.gravity_m_s2, **options)


@dataclass(frozen=True)
class Topic:
    """One logged topic instance: PX4's name, its fields ((ULog type, name, array length or 0), with
    ``timestamp`` uint64 us first as in PX4), the values of n samples (``values(rows, status, ctx)`` ->
    field name -> (n,) or (n, k)), its rate, and whether this vehicle has it."""

    name: str
    fields: tuple[tuple[str, str, int], ...]
    values: Callable[[np.ndarray, np.ndarray, Context], dict[str, np.ndarray]]
    rate_hz: float = LOG_RATE_HZ
    multi_id: int = 0
    available: Callable[[Context], bool] = lambda ctx: True

    @functools.cached_property
    def dtype(self) -> np.dtype:
        return np.dtype([(n, NUMPY_TYPE[t], (k,)) if k else (n, NUMPY_TYPE[t]) for t, n, k in self.fields])

    def format_text(self) -> str:
        """The 'F' message body: ``name:type field;type[k] field;...``."""
        return f"{self.name}:" + "".join(f"{t}[{k}] {n};" if k else f"{t} {n};" for t, n, k in self.fields)


def _c(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[:, OUT[name]]


def _s(status: np.ndarray, name: str) -> np.ndarray:
    return status[:, STATUS[name]][:, 0]


def _padded(values: np.ndarray, width: int) -> np.ndarray:
    """(n, k) values in the first k of ``width`` columns, NaN after (PX4: NaN is an unused output)."""
    out = np.full((len(values), width), np.nan)
    out[:, :values.shape[1]] = values
    return out


def _local_position(pos: str, vel: str, quat: str):
    """vehicle_local_position from the OUT columns ``pos``, ``vel``, ``quat`` (the estimate or the truth)."""
    def values(rows, status, ctx):
        p, v, a = _c(rows, pos), _c(rows, vel), telemetry.held_acceleration_ned(_c(rows, "acc_ned_m_s2"),
                                                                                 _c(rows, "on_ground")[:, 0])
        true = np.ones(len(rows), dtype=bool)
        return {"xy_valid": true, "z_valid": true, "v_xy_valid": true, "v_z_valid": true,
                "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2],
                "ax": a[:, 0], "ay": a[:, 1], "az": a[:, 2], "heading": telemetry.heading_rad(_c(rows, quat)),
                "xy_global": true, "z_global": true,
                "ref_lat": np.full(len(rows), ctx.home.lat_deg), "ref_lon": np.full(len(rows), ctx.home.lon_deg),
                "ref_alt": np.full(len(rows), ctx.home.alt_m)}
    return values


def _thrust_body(rows, ctx):
    """The requested force F_d (eq. 17) in body FRD over the full thrust of four rotors (PX4's thrust_body, -1..1)."""
    return telemetry.world_to_body(_c(rows, "est_quat"), _c(rows, "cmd_force_ned_n")) / ctx.max_thrust_n


_T = "uint64_t", "timestamp", 0
_TS = "uint64_t", "timestamp_sample", 0
_F = "float"
_LOCAL_POSITION_FIELDS = (
    _T, _TS, ("bool", "xy_valid", 0), ("bool", "z_valid", 0), ("bool", "v_xy_valid", 0), ("bool", "v_z_valid", 0),
    (_F, "x", 0), (_F, "y", 0), (_F, "z", 0), (_F, "vx", 0), (_F, "vy", 0), (_F, "vz", 0),
    (_F, "ax", 0), (_F, "ay", 0), (_F, "az", 0), (_F, "heading", 0), ("bool", "xy_global", 0), ("bool", "z_global", 0),
    ("double", "ref_lat", 0), ("double", "ref_lon", 0), (_F, "ref_alt", 0))
MOTOR_CONTROLS, SERVO_CONTROLS, OUTPUTS = 12, 8, 16   # PX4's array lengths (ActuatorMotors, ActuatorServos, ActuatorOutputs)


def _servo_control(rows, ctx):
    """Tilt angles mapped onto PX4's servo range: -1 at tilt_min, 1 at tilt_max."""
    lo, hi = ctx.tilt_min_rad, ctx.tilt_max_rad
    return (2.0 * _c(rows, "tilt_rad") - (hi + lo)) / (hi - lo)


def _sensor_combined(rows, status, ctx):
    n, dt_us = len(rows), round(1e6 / LOG_RATE_HZ)
    return {"gyro_rad": _c(rows, "est_omega_frd_rad_s"), "gyro_integral_dt": np.full(n, dt_us),
            "accelerometer_timestamp_relative": np.zeros(n),
            "accelerometer_m_s2": telemetry.row_specific_force_frd(rows, ctx.gravity_m_s2),
            "accelerometer_integral_dt": np.full(n, dt_us)}


# this vehicle's own topics (tiltsitl_*, no clash with PX4's): field -> the OUT column it holds, each a 3-vector
# (force in N, moment in N m; the frame in the name): the requested wrench (eqs. 17, 25), what the observers
# estimate (eqs. 19, 27), the simulated true and total disturbances, what saturation lost
OWN_TOPICS: dict[str, dict[str, str]] = {
    "tiltsitl_wrench_setpoint": {"force_ned_n": "cmd_force_ned_n", "moment_frd_nm": "cmd_moment_frd_nm"},
    "tiltsitl_eso_estimate": {"force_ned_n": "eso_force_ned_n", "moment_frd_nm": "eso_moment_frd_nm"},
    "tiltsitl_true_disturbance": {"force_ned_n": "dist_force_ned_n", "moment_frd_nm": "dist_moment_frd_nm"},
    "tiltsitl_total_disturbance": {"force_ned_n": "total_dist_force_ned_n", "moment_frd_nm": "total_dist_moment_frd_nm"},
    "tiltsitl_lost_wrench": {"force_frd_n": "lost_force_frd_n", "moment_frd_nm": "lost_moment_frd_nm"},
}
# OUT column -> (topic, field) of the ULog that holds it
COLUMN_TOPIC: dict[str, tuple[str, str]] = {col: (topic, field) for topic, fields in OWN_TOPICS.items()
                                            for field, col in fields.items()}


def _vectors(columns: dict[str, str]):
    return lambda rows, status, ctx: {field: _c(rows, col) for field, col in columns.items()}


# msg/versioned/*.msg of PX4-Autopilot: the fields this vehicle has, in PX4's order and types
TOPICS: tuple[Topic, ...] = (
    # the estimate the controllers flew on (the truth while SIM_SENS_PRESET is 0), and the truth as PX4
    # SITL logs it (*_groundtruth), which Flight Review draws beside the estimate
    Topic("vehicle_local_position", _LOCAL_POSITION_FIELDS, _local_position("est_pos_ned_m", "est_vel_ned_m_s", "est_quat")),
    Topic("vehicle_local_position_groundtruth", _LOCAL_POSITION_FIELDS,
          _local_position("pos_ned_m", "vel_ned_m_s", "quat")),
    Topic("vehicle_attitude", (_T, _TS, (_F, "q", 4)), lambda r, s, c: {"q": _c(r, "est_quat")}),
    Topic("vehicle_attitude_groundtruth", (_T, _TS, (_F, "q", 4)), lambda r, s, c: {"q": _c(r, "quat")}),
    Topic("vehicle_angular_velocity", (_T, _TS, (_F, "xyz", 3)), lambda r, s, c: {"xyz": _c(r, "est_omega_frd_rad_s")}),
    Topic("vehicle_angular_velocity_groundtruth", (_T, _TS, (_F, "xyz", 3)),
          lambda r, s, c: {"xyz": _c(r, "omega_frd_rad_s")}),
    Topic("vehicle_attitude_setpoint", (_T, (_F, "yaw_sp_move_rate", 0), (_F, "q_d", 4), (_F, "thrust_body", 3)),
          lambda r, s, c: {"yaw_sp_move_rate": np.zeros(len(r)), "q_d": _c(r, "sp_quat"), "thrust_body": _thrust_body(r, c)}),
    Topic("vehicle_rates_setpoint", (_T, (_F, "roll", 0), (_F, "pitch", 0), (_F, "yaw", 0), (_F, "thrust_body", 3)),
          lambda r, s, c: {"roll": _c(r, "sp_omega_frd_rad_s")[:, 0], "pitch": _c(r, "sp_omega_frd_rad_s")[:, 1],
                           "yaw": _c(r, "sp_omega_frd_rad_s")[:, 2], "thrust_body": _thrust_body(r, c)}),
    Topic("vehicle_local_position_setpoint",
          (_T, (_F, "x", 0), (_F, "y", 0), (_F, "z", 0), (_F, "yaw", 0), (_F, "yawspeed", 0),
           (_F, "vx", 0), (_F, "vy", 0), (_F, "vz", 0), (_F, "acceleration", 3), (_F, "jerk", 3), (_F, "thrust", 3)),
          lambda r, s, c: {**dict(zip("xyz", _c(r, "sp_pos_ned_m").T)), **dict(zip(("vx", "vy", "vz"), _c(r, "sp_vel_ned_m_s").T)),
                           "yaw": telemetry.heading_rad(_c(r, "sp_quat")), "yawspeed": np.full(len(r), np.nan),
                           "acceleration": np.full((len(r), 3), np.nan), "jerk": np.full((len(r), 3), np.nan),
                           "thrust": _c(r, "cmd_force_ned_n") / c.max_thrust_n}),
    Topic("actuator_motors", (_T, _TS, ("uint16_t", "reversible_flags", 0), (_F, "control", MOTOR_CONTROLS)),
          lambda r, s, c: {"reversible_flags": np.zeros(len(r)),
                           "control": _padded((_c(r, "motor_rad_s") / c.motor_max_rad_s) ** 2, MOTOR_CONTROLS)}),
    Topic("actuator_servos", (_T, _TS, (_F, "control", SERVO_CONTROLS)),
          lambda r, s, c: {"control": _padded(_servo_control(r, c), SERVO_CONTROLS)}),
    # two output groups, two instances, as PX4's output drivers publish theirs: the motors (rad/s), the tilts (rad)
    Topic("actuator_outputs", (_T, ("uint8_t", "noutputs", 0), (_F, "output", OUTPUTS)),
          lambda r, s, c: {"noutputs": np.full(len(r), 4), "output": _padded(_c(r, "motor_rad_s"), OUTPUTS)}),
    Topic("actuator_outputs", (_T, ("uint8_t", "noutputs", 0), (_F, "output", OUTPUTS)),
          lambda r, s, c: {"noutputs": np.full(len(r), 4), "output": _padded(_c(r, "tilt_rad"), OUTPUTS)}, multi_id=1),
    Topic("vehicle_status",
          (_T, ("uint8_t", "arming_state", 0), ("uint8_t", "nav_state", 0), ("uint8_t", "vehicle_type", 0),
           ("bool", "failsafe", 0), ("bool", "is_vtol", 0), ("bool", "is_vtol_tailsitter", 0),
           ("bool", "in_transition_mode", 0), ("uint8_t", "system_type", 0), ("uint8_t", "system_id", 0),
           ("uint8_t", "component_id", 0)),
          lambda r, s, c: {"arming_state": np.where(_s(s, "armed") > 0.5, ARMING_STATE_ARMED, ARMING_STATE_DISARMED),
                           "nav_state": _s(s, "nav_state"), "vehicle_type": np.full(len(r), VEHICLE_TYPE_ROTARY_WING),
                           "system_type": np.full(len(r), telemetry.mavlink.MAV_TYPE_QUADROTOR),
                           "system_id": np.full(len(r), c.system_id), "component_id": np.full(len(r), c.component_id)},
          rate_hz=STATE_RATE_HZ),
    Topic("vehicle_land_detected",
          (_T, ("bool", "freefall", 0), ("bool", "ground_contact", 0), ("bool", "maybe_landed", 0), ("bool", "landed", 0)),
          lambda r, s, c: {"ground_contact": _c(r, "on_ground")[:, 0] > 0.5, "maybe_landed": _s(s, "landed") > 0.5,
                           "landed": _s(s, "landed") > 0.5},
          rate_hz=STATE_RATE_HZ),
    Topic("battery_status",
          (_T, ("bool", "connected", 0), (_F, "voltage_v", 0), (_F, "current_a", 0), (_F, "discharged_mah", 0),
           (_F, "remaining", 0)),
          lambda r, s, c: {"connected": np.ones(len(r)), "voltage_v": _s(s, "battery_voltage_v"),
                           "current_a": _s(s, "battery_current_a"), "discharged_mah": _s(s, "battery_discharged_mah"),
                           "remaining": _s(s, "battery_remaining")},
          rate_hz=STATE_RATE_HZ, available=lambda c: c.battery),
    Topic("sensor_combined",
          (_T, (_F, "gyro_rad", 3), ("uint32_t", "gyro_integral_dt", 0), ("int32_t", "accelerometer_timestamp_relative", 0),
           (_F, "accelerometer_m_s2", 3), ("uint32_t", "accelerometer_integral_dt", 0)),
          _sensor_combined, available=lambda c: c.sensors),
    *(Topic(name, (_T, *((_F, f, 3) for f in columns)), _vectors(columns)) for name, columns in OWN_TOPICS.items()),
)


def topics_of(ctx: Context) -> list[Topic]:
    """The topics this vehicle logs (battery_status, sensor_combined only where it has them)."""
    return [t for t in TOPICS if t.available(ctx)]


# --- messages --------------------------------------------------------------------------------------------

def message(msg_type: str, payload: bytes) -> bytes:
    """One ULog message: uint16 size, uint8 type, payload."""
    if len(payload) > MAX_MSG_BYTES:
        raise ValueError(f"a ULog '{msg_type}' message holds at most {MAX_MSG_BYTES} bytes, got {len(payload)}")
    return struct.pack("<HB", len(payload), TYPE[msg_type]) + payload


def header(start_time_us: int) -> bytes:
    return MAGIC + bytes([FILE_VERSION]) + struct.pack("<Q", start_time_us)


def flag_bits() -> bytes:
    """No compat or incompat flag: nothing appended (the file is written front to back)."""
    return message("B", bytes(FLAG_BITS_BYTES))


def _keyed(key: str, value: bytes) -> bytes:
    k = key.encode()
    return bytes([len(k)]) + k + value


def info(name: str, value) -> bytes:
    """An 'I' message: a str as char[len], an int as int32_t (uint32_t for ver_*_release, as PX4 writes them)."""
    if isinstance(value, str):
        v = value.encode()
        return message("I", _keyed(f"char[{len(v)}] {name}", v))
    kind, code = ("uint32_t", "<I") if name.endswith("_release") else ("int32_t", "<i")
    return message("I", _keyed(f"{kind} {name}", struct.pack(code, value)))


def _param_payload(name: str, value: float) -> bytes:
    """The key and value of a parameter: INT32 where the registry says ``integer``, else float."""
    p = BY_NAME.get(name)
    if p is not None and p.integer:
        return _keyed(f"{INTEGER_PARAM} {name}", struct.pack("<i", int(round(value))))
    return _keyed(f"{FLOAT_PARAM} {name}", struct.pack("<f", value))


def parameter(name: str, value: float) -> bytes:
    return message("P", _param_payload(name, value))


def parameter_default(name: str, value: float) -> bytes:
    return message("Q", bytes([DEFAULT_TYPE_SYSTEM]) + _param_payload(name, value))


@functools.cache
def _defaults() -> dict[str, bytes]:
    """The 'Q' message of every registry parameter (its default), made once."""
    return {p.name: parameter_default(p.name, p.default) for p in PARAMS}


def _default_of(name: str) -> bytes:
    """The 'Q' message of ``name``: made once for the registry's own, anew for a user controller's parameter
    registered after the first log (control/user.py)."""
    made = _defaults().get(name)
    return made if made is not None else parameter_default(name, BY_NAME[name].default)


def add_logged(msg_id: int, topic: Topic) -> bytes:
    return message("A", struct.pack("<BH", topic.multi_id, msg_id) + topic.name.encode())


def logged_string(severity: int, time_us: int, text: str) -> bytes:
    """An 'L' message: the MAVLink severity (0 emergency .. 7 debug) as PX4's logger writes it, '0' + severity."""
    return message("L", struct.pack("<BQ", LOG_LEVEL_ZERO + int(severity), int(time_us)) + text.encode())


def sync() -> bytes:
    return message("S", SYNC_MAGIC)


def definitions(topics: list[Topic], infos: dict, params: dict[str, float], start_time_us: int = 0) -> bytes:
    """Header, flag bits, the formats of ``topics``, the info, the parameters (values ``params``, the
    registry's defaults as 'Q'), then the subscriptions: msg_id k for the k-th of ``topics``."""
    formats = dict.fromkeys(t.format_text() for t in topics)   # one per topic name (instances share it)
    parts = [header(start_time_us), flag_bits(), *(message("F", f.encode()) for f in formats),
             *(info(k, v) for k, v in infos.items()),
             *(parameter(n, v) for n, v in params.items()),
             *(_default_of(n) for n in params if n in BY_NAME),
             *(add_logged(i, t) for i, t in enumerate(topics))]
    return b"".join(parts)


@functools.cache
def _version() -> str:
    try:
        return importlib.metadata.version("tiltsitl")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def default_infos(ctx: Context, airframe_name: str, start_unix_s: float | None = None) -> dict:
    """What Flight Review's info table reads (sys_name, ver_hw, ver_sw, sys_os_name, time_ref_utc)."""
    return {"sys_name": "tiltsitl", "ver_hw": "SITL", "ver_sw": _version(), "sys_os_name": "Linux",
            "sys_mcu": "tiltsitl simulation core", "sys_airframe": airframe_name, "time_ref_utc": 0,
            **({"sys_utc_start_us": str(round(start_unix_s * 1e6))} if start_unix_s is not None else {})}


# --- logged data, many rows at once -------------------------------------------------------------------------

def _due(t: np.ndarray, topic: Topic, k: int, next_due_s: list[float] | None) -> np.ndarray:
    """The rows at which ``topic`` (the k-th) is logged; moves its ``next_due_s`` on past them."""
    idx = due_rows(t, topic.rate_hz)
    if next_due_s is not None and len(idx):
        idx = idx[t[idx] + 1e-9 >= next_due_s[k]]
        if len(idx):
            next_due_s[k] = (np.floor(t[idx[-1]] * topic.rate_hz + 1e-6) + 1.0) / topic.rate_hz
    return idx


@functools.lru_cache(maxsize=64)
def _message_dtype(topics: tuple[tuple[int, Topic], ...]) -> np.dtype:
    """The messages of several topics one after the other, as one packed record: per topic its header
    (uint16 size, uint8 'D'), its msg_id, its fields (named ``k:field``)."""
    fields = []
    for k, topic in topics:
        fields += [(f"{k}:size", "<u2"), (f"{k}:type", "u1"), (f"{k}:msg_id", "<u2")]
        fields += [(f"{k}:{name}", *spec) for name, *spec in topic.dtype.descr]
    return np.dtype(fields)


def encode_samples(topics: list[Topic], rows: np.ndarray, status: np.ndarray, ctx: Context,
                   next_due_s: list[float] | None = None) -> bytes:
    """The 'D' messages of every topic at its rate over ``rows`` (R, OUT.size) with ``status`` (R, STATUS.size)
    (the k-th topic is msg_id k). ``next_due_s`` (per topic, updated): the first time each topic is due
    at (a recorder that encodes batch after batch keeps each topic's cadence across batches).

    The topics logged at the same rows form a group; a group is one numpy record per row holding the
    messages of all its topics side by side, filled field by field for all rows at once, and its bytes
    are those records one after the other. Each topic's messages are thus in time order (the ULog
    format asks it per subscription), the groups one after the other within the batch."""
    t = rows[:, OUT.time_s]
    stamps = np.round(t * 1e6).astype(np.uint64)
    groups: dict[bytes, tuple[np.ndarray, list]] = {}
    for k, topic in enumerate(topics):
        idx = _due(t, topic, k, next_due_s)
        if len(idx):
            groups.setdefault(idx.tobytes(), (idx, []))[1].append((k, topic))
    out = []
    for idx, members in groups.values():
        every = len(idx) == len(rows)   # at every row: no gathering
        r, st, ts = (rows, status, stamps) if every else (rows[idx], status[idx], stamps[idx])
        rec = np.zeros(len(idx), dtype=_message_dtype(tuple(members)))
        for k, topic in members:
            rec[f"{k}:size"] = 2 + topic.dtype.itemsize
            rec[f"{k}:type"] = TYPE["D"]
            rec[f"{k}:msg_id"] = k
            rec[f"{k}:timestamp"] = ts
            if topic.fields[1][1] == "timestamp_sample":
                rec[f"{k}:timestamp_sample"] = ts
            for name, value in topic.values(r, st, ctx).items():
                rec[f"{k}:{name}"] = value
        out.append(rec.tobytes())
    return b"".join(out)


def headless_status(n: int, armed: bool = True, custom_mode: int = modes.OFFBOARD, on_ground=None) -> np.ndarray:
    """STATUS rows of a headless run: armed, one mode, landed where the ground holds it, no battery."""
    s = np.full((n, STATUS.size), np.nan)
    s[:, STATUS.armed] = 1.0 if armed else 0.0
    s[:, STATUS.nav_state] = NAV_STATE.get(custom_mode, NAV_STATE_UNKNOWN)
    s[:, STATUS.landed] = 0.0 if on_ground is None else np.asarray(on_ground, dtype=float)
    return s


# --- the file --------------------------------------------------------------------------------------------

class UlogWriter:
    """An append-only .ulg. ``write(data)`` queues whole messages; they reach the file every
    ``flush_interval_s`` (``flush_if_due``) and on ``flush``/``close``. A flush that fails (a full disk,
    a file too large) cuts the file back to its last complete flush and raises UlogError: what is in the
    file is then always whole messages. Usable as a context manager."""

    def __init__(self, path: str | Path, flush_interval_s: float = FLUSH_INTERVAL_S):
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        except OSError as e:
            raise UlogError(e.errno, f"cannot create ULog {self.path}: {e.strerror}") from e
        self._pending = bytearray()
        self.written = 0             # bytes in the file, all of them whole messages
        self._last_flush = time.monotonic()

    @property
    def closed(self) -> bool:
        return self._fd is None

    def write(self, data: bytes) -> None:
        if self._fd is None:
            raise UlogError(f"ULog {self.path} is closed")
        self._pending += data

    def due(self) -> bool:
        """The last flush is ``flush_interval_s`` old."""
        return time.monotonic() - self._last_flush >= self.flush_interval_s

    def flush_if_due(self) -> None:
        if self.due():
            self.flush()

    def flush(self) -> None:
        self._last_flush = time.monotonic()
        if self._fd is None or not self._pending:
            return
        data, self._pending = memoryview(bytes(self._pending)), bytearray()
        done = 0
        try:
            while done < len(data):
                n = os.write(self._fd, data[done:])
                if n == 0:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                done += n
        except OSError as e:
            self._cut_back()
            raise UlogError(e.errno, f"cannot write ULog {self.path}: {e.strerror}; it ends after "
                                     f"{self.written} bytes of whole messages") from e
        self.written += done

    def _cut_back(self) -> None:
        """Drop a flush written in part: the file ends at its last whole message."""
        try:
            os.ftruncate(self._fd, self.written)
        except OSError:
            pass    # not a regular file (/dev/full): nothing was kept of it anyway

    def close(self) -> None:
        if self._fd is None:
            return
        try:
            self.flush()
        finally:
            fd, self._fd = self._fd, None
            os.close(fd)

    def __enter__(self) -> "UlogWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_headless(path: str | Path, log_rows: np.ndarray, airframe, params: dict[str, float], *,
                   start_unix_s: float | None = None, sensors: bool | None = None) -> int:
    """The ULog of a whole headless run (rows (R, OUT.size) of the core's log at the .tlog's rate): every
    topic of ``topics_of``, armed in OFFBOARD throughout, the parameters ``params`` (user units; the
    registry's defaults for the rest). Returns the bytes written."""
    rows = np.asarray(log_rows, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != OUT.size:
        raise ValueError(f"log rows must be (R, {OUT.size}), got shape {rows.shape}")
    values = {p.name: p.default for p in PARAMS} | dict(params)
    home = Home(values["SIM_HOME_LAT"], values["SIM_HOME_LON"], values["SIM_HOME_ALT"])
    ctx = Context.of(airframe, sensors=bool(values.get("SIM_SENS_PRESET", 0)) if sensors is None else sensors, home=home)
    topics = topics_of(ctx)
    data = definitions(topics, default_infos(ctx, airframe.name, start_unix_s), values)
    data += encode_samples(topics, rows, headless_status(len(rows), on_ground=rows[:, OUT.on_ground]), ctx)
    with UlogWriter(path) as w:
        w.write(data)
    return len(data)


# --- reading: what a file holds and where it is damaged -----------------------------------------------------

@dataclass
class Scan:
    """A walk over a file's messages: how many, the bytes they cover, and what is wrong (empty: nothing)."""

    size: int
    messages: int = 0
    complete_bytes: int = 0
    problems: list[str] = field(default_factory=list)


def scan(path: str | Path) -> Scan:
    """Walk the messages of the .ulg at ``path`` by their headers; say where it is cut short (a message
    that runs past the end) or damaged (an unknown message type, a size of 0). ValueError: not a ULog."""
    data = Path(path).read_bytes()
    s = Scan(len(data))
    if len(data) < HEADER_BYTES or data[:len(MAGIC)] != MAGIC:
        raise ValueError(f"{path} is not a ULog file (no ULog header)")
    pos = HEADER_BYTES
    known = set(TYPE.values())
    while pos + MSG_HEADER_BYTES <= len(data):
        size, kind = struct.unpack_from("<HB", data, pos)
        if kind not in known or size == 0:
            s.problems.append(f"damaged at byte {pos} of {len(data)}: message type {kind} size {size} "
                              f"(the readers skip to the next readable message)")
            break
        if pos + MSG_HEADER_BYTES + size > len(data):
            break
        pos += MSG_HEADER_BYTES + size
        s.messages += 1
    s.complete_bytes = pos
    if not s.problems and pos != len(data):
        s.problems.append(f"cut short: its last message ends past the end of the file ({len(data) - pos} bytes "
                          f"of a message after byte {pos} of {len(data)}; the log is read up to there)")
    return s
