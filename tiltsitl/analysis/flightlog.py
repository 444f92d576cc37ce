"""A flight as aligned arrays, read from a .tlog (ours, MAVProxy's or QGroundControl's), from a ULog
(``.ulg``: ours, through pyulog) or built straight from the simulation core's output rows.

``FlightData`` holds every channel on one time base: the ``time_boot_ms`` of LOCAL_POSITION_NED.
The other streams are sampled onto it by holding their latest value (zero-order hold, at most
``MAX_HOLD_S`` old; NaN before the first and after a gap). A channel that a log lacks altogether
(a foreign vehicle sends no DEBUG_VECT named ESO_F, say) is None. Setpoint components that the
vehicle does not track (ignore bits of POSITION_TARGET_LOCAL_NED / ATTITUDE_TARGET) are NaN.

Conventions as docs/frames.md: world NED, body FRD, quaternions scalar first (body to world).
``ACTUATOR_OUTPUT_STATUS`` is read as tiltsitl sends it: actuator[0..3] motor speeds (rad/s),
actuator[4..7] tilt angles (rad).
"""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.mavlink.wire import POS_IGNORE, RATE_IGNORE, VEL_IGNORE, is_parameter, param_value_of, statustext_text
from tiltsitl.telemetry import tlog, ulog
from tiltsitl.telemetry.messages import DEBUG_VECTS

MAX_HOLD_S = 1.0              # a held sample older than this is a gap (NaN)
SATURATION_REL_TOL = 1e-6     # saturated: the lost wrench exceeds this fraction of the requested one ...
SATURATION_FLOOR = 1.0        # ... or of this (N, N m), whichever is larger (round-off is ~1e-14)
_US_PER_MS, _US_PER_S = 1000, 1e6

# DEBUG_VECT name -> FlightData field: the FlightData fields carry the names of the OUT columns
_VECTOR_FIELDS = DEBUG_VECTS
_MOTORS, _TILTS = slice(0, 4), slice(4, 8)


@dataclass
class FlightData:
    """One flight, every array (N, ...) on the samples of ``time_s``; None: not in the source."""

    time_s: np.ndarray                              # (N,) vehicle time since boot
    pos_ned_m: np.ndarray                           # (N, 3)
    quat: np.ndarray                                # (N, 4) body FRD -> world NED
    vel_ned_m_s: np.ndarray | None = None           # (N, 3)
    omega_frd_rad_s: np.ndarray | None = None       # (N, 3)
    pos_sp_ned_m: np.ndarray | None = None          # (N, 3) position target, NaN where not tracked
    vel_sp_ned_m_s: np.ndarray | None = None        # (N, 3) velocity the position loop asked for (v_d)
    quat_sp: np.ndarray | None = None               # (N, 4) attitude target, NaN in rate mode
    omega_sp_frd_rad_s: np.ndarray | None = None    # (N, 3) rate the attitude loop asked for (omega_d)
    motor_rad_s: np.ndarray | None = None           # (N, 4)
    tilt_rad: np.ndarray | None = None              # (N, 4)
    eso_force_ned_n: np.ndarray | None = None       # (N, 3) observer's disturbance force, world
    eso_moment_frd_nm: np.ndarray | None = None     # (N, 3) observer's disturbance moment, body
    dist_force_ned_n: np.ndarray | None = None      # (N, 3) true disturbance force, world
    dist_moment_frd_nm: np.ndarray | None = None    # (N, 3) true disturbance moment, body
    total_dist_force_ned_n: np.ndarray | None = None    # (N, 3) true total disturbance m_nom xi_2, world
    total_dist_moment_frd_nm: np.ndarray | None = None  # (N, 3) true total disturbance J_nom zeta_2, body
    cmd_force_ned_n: np.ndarray | None = None       # (N, 3) F_d, world
    cmd_moment_frd_nm: np.ndarray | None = None     # (N, 3) M_d, body
    lost_force_frd_n: np.ndarray | None = None      # (N, 3) wrench lost to saturation, body
    lost_moment_frd_nm: np.ndarray | None = None    # (N, 3)
    saturated: np.ndarray | None = None             # (N,) bool, see saturated_from_lost

    def __post_init__(self):
        self.saturated = self.saturated if self.saturated is not None else saturated_from_lost(self)

    def __len__(self) -> int:
        return len(self.time_s)

    def channels(self) -> dict[str, np.ndarray | None]:
        """Field name -> array (or None), in declaration order."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_out_rows(cls, rows: np.ndarray) -> "FlightData":
        """The flight in the core's log rows (R, OUT.size) directly, at the log's full rate."""
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != OUT.size:
            raise ValueError(f"out rows must be (R, {OUT.size}), got shape {rows.shape}")
        col = lambda name: rows[:, OUT[name]].copy()  # noqa: E731
        return cls(
            time_s=rows[:, OUT.time_s].copy(), pos_ned_m=col("pos_ned_m"), quat=col("quat"),
            vel_ned_m_s=col("vel_ned_m_s"), omega_frd_rad_s=col("omega_frd_rad_s"),
            pos_sp_ned_m=col("sp_pos_ned_m"), vel_sp_ned_m_s=col("sp_vel_ned_m_s"), quat_sp=col("sp_quat"),
            omega_sp_frd_rad_s=col("sp_omega_frd_rad_s"), motor_rad_s=col("motor_rad_s"), tilt_rad=col("tilt_rad"),
            **{column: col(column) for column in _VECTOR_FIELDS.values()},
        )


def saturated_from_lost(flight: FlightData) -> np.ndarray | None:
    """Samples at which allocation saturated: the wrench lost to the actuator limits is more than
    SATURATION_REL_TOL of the requested one (force or moment). None without the LOST_* channels."""
    if flight.lost_force_frd_n is None or flight.lost_moment_frd_nm is None:
        return None
    return saturated_rows(flight.lost_force_frd_n, flight.cmd_force_ned_n, flight.lost_moment_frd_nm,
                          flight.cmd_moment_frd_nm)


def saturated_rows(lost_force, cmd_force, lost_moment, cmd_moment) -> np.ndarray:
    """saturated_from_lost on arrays (..., 3) of any leading shape (one flight, or a batch of them);
    a requested wrench of None counts as zero."""
    result = np.zeros(lost_force.shape[:-1], dtype=bool)
    for lost, cmd in ((lost_force, cmd_force), (lost_moment, cmd_moment)):
        requested = np.linalg.norm(cmd, axis=-1) if cmd is not None else 0.0
        result |= np.linalg.norm(lost, axis=-1) > SATURATION_REL_TOL * np.maximum(requested, SATURATION_FLOOR)
    return result


# --- reading a .tlog -------------------------------------------------------------------------------

@dataclass
class _Series:
    """One stream of a log: sample times (us since boot) and values (S, k)."""

    time_us: np.ndarray
    values: np.ndarray


def _collect(path: Path, system_id: int, component_id: int) -> dict[str, list]:
    """Message type (DEBUG_VECT: "DEBUG_VECT:<name>") -> the messages of the vehicle, in log order."""
    wanted = {"LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE", "POSITION_TARGET_LOCAL_NED",
              "ATTITUDE_TARGET", "ACTUATOR_OUTPUT_STATUS", "DEBUG_VECT"}
    found: dict[str, list] = {}
    for msg in tlog.read_messages(path):
        kind = msg.get_type()
        if kind not in wanted or msg.get_srcSystem() != system_id or msg.get_srcComponent() != component_id:
            continue
        if kind == "DEBUG_VECT":
            kind = f"DEBUG_VECT:{msg.name}"
        found.setdefault(kind, []).append(msg)
    return found


def _stream(found: dict[str, list], kind: str, time_field: str, us_per_unit: float, values_of) -> _Series | None:
    """The messages ``kind`` as a time-sorted series; ``values_of(messages) -> (S, k)``. None if absent."""
    msgs = found.get(kind)
    if not msgs:
        return None
    t = np.array([getattr(m, time_field) for m in msgs], dtype=float) * us_per_unit
    v = np.asarray(values_of(msgs), dtype=float).reshape(len(msgs), -1)
    order = np.argsort(t, kind="stable")
    return _Series(t[order], v[order])


def _attrs(*names: str):
    """values_of for plain fields: messages -> (S, len(names))."""
    return lambda msgs: [[getattr(m, name) for name in names] for m in msgs]


def _hold(series: _Series | None, base_us: np.ndarray) -> np.ndarray | None:
    """The series sampled at base_us by its latest value at or before each time (NaN if none within MAX_HOLD_S)."""
    if series is None:
        return None
    i = np.searchsorted(series.time_us, base_us, side="right") - 1
    ok = i >= 0
    ok[ok] = base_us[ok] - series.time_us[i[ok]] <= MAX_HOLD_S * _US_PER_S
    out = np.full((len(base_us), series.values.shape[1]), np.nan)
    out[ok] = series.values[i[ok]]
    return out


def _ignored(mask: np.ndarray, bits) -> np.ndarray:
    """(S, len(bits)) bool: which bits are set in each type_mask."""
    return (mask[:, None].astype(np.int64) & np.asarray(bits, dtype=np.int64)) != 0


def _position_target(msgs: list) -> np.ndarray:
    """(S, 6): position and velocity targets, NaN where the type_mask ignores them or the frame is not LOCAL_NED."""
    v = np.array([[m.x, m.y, m.z, m.vx, m.vy, m.vz] for m in msgs], dtype=float)
    mask = np.array([m.type_mask for m in msgs])
    ignored = np.hstack([_ignored(mask, POS_IGNORE), _ignored(mask, VEL_IGNORE)])
    ignored |= np.array([m.coordinate_frame != mavlink.MAV_FRAME_LOCAL_NED for m in msgs])[:, None]
    v[ignored] = np.nan
    return v


def _attitude_target(msgs: list) -> np.ndarray:
    """(S, 7): q and body rates, NaN where the type_mask ignores them."""
    v = np.array([list(m.q) + [m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate] for m in msgs], dtype=float)
    mask = np.array([m.type_mask for m in msgs])
    att_ignored = _ignored(mask, [mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE])
    v[:, :4][np.repeat(att_ignored, 4, axis=1)] = np.nan
    v[:, 4:][_ignored(mask, RATE_IGNORE)] = np.nan
    return v


def _attitude_from_euler(msgs: list) -> np.ndarray:
    """(S, 7) quaternion and rates from ATTITUDE (for logs without ATTITUDE_QUATERNION)."""
    return np.array([[*quat_from_euler(m.roll, m.pitch, m.yaw), m.rollspeed, m.pitchspeed, m.yawspeed] for m in msgs])


def vehicles(path: str | Path, component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> dict[int, dict[str, float]]:
    """The vehicles of a .tlog (one, or every vehicle of a swarm): system id -> its parameters as the
    log last shows them (PARAM_VALUE; empty when it holds none), for every system whose component
    ``component_id`` sent LOCAL_POSITION_NED, sorted by system id."""
    found: dict[int, dict[str, float]] = {}
    params: dict[int, dict[str, float]] = {}
    for msg in tlog.read_messages(path):
        if msg.get_srcComponent() != component_id:
            continue
        kind, sysid = msg.get_type(), msg.get_srcSystem()
        if kind == "LOCAL_POSITION_NED":
            found.setdefault(sysid, {})
        elif kind == "PARAM_VALUE" and is_parameter(msg):
            params.setdefault(sysid, {})[statustext_text(msg.param_id)] = param_value_of(msg)
    return {k: params.get(k, {}) for k in sorted(found)}


def read_tlog(path: str | Path, system_id: int = 1,
              component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> FlightData:
    """The flight of vehicle ``system_id``/``component_id`` in a .tlog, on the time base of its
    LOCAL_POSITION_NED. The attitude comes from ATTITUDE_QUATERNION, or ATTITUDE when a log has none."""
    path = Path(path)
    found = _collect(path, system_id, component_id)
    who = f"from system {system_id} component {component_id}"
    ms, us = float(_US_PER_MS), 1.0
    local = _stream(found, "LOCAL_POSITION_NED", "time_boot_ms", ms, _attrs("x", "y", "z", "vx", "vy", "vz"))
    if local is None:
        raise ValueError(f"{path}: no LOCAL_POSITION_NED {who}")
    att = (_stream(found, "ATTITUDE_QUATERNION", "time_boot_ms", ms,
                   _attrs("q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"))
           or _stream(found, "ATTITUDE", "time_boot_ms", ms, _attitude_from_euler))
    if att is None:
        raise ValueError(f"{path}: no ATTITUDE_QUATERNION or ATTITUDE {who}")
    base = local.time_us
    attitude = _hold(att, base)
    pos_target = _hold(_stream(found, "POSITION_TARGET_LOCAL_NED", "time_boot_ms", ms, _position_target), base)
    att_target = _hold(_stream(found, "ATTITUDE_TARGET", "time_boot_ms", ms, _attitude_target), base)
    actuators = _hold(_stream(found, "ACTUATOR_OUTPUT_STATUS", "time_usec", us,
                              lambda msgs: [m.actuator[:_TILTS.stop] for m in msgs]), base)
    vectors = {column: _hold(_stream(found, f"DEBUG_VECT:{name}", "time_usec", us, _attrs("x", "y", "z")), base)
               for name, column in _VECTOR_FIELDS.items()}
    part = lambda a, s: None if a is None else a[:, s]  # noqa: E731
    return FlightData(
        time_s=base / _US_PER_S, pos_ned_m=local.values[:, :3], vel_ned_m_s=local.values[:, 3:],
        quat=attitude[:, :4], omega_frd_rad_s=attitude[:, 4:],
        pos_sp_ned_m=part(pos_target, slice(0, 3)), vel_sp_ned_m_s=part(pos_target, slice(3, 6)),
        quat_sp=part(att_target, slice(0, 4)), omega_sp_frd_rad_s=part(att_target, slice(4, 7)),
        motor_rad_s=part(actuators, _MOTORS), tilt_rad=part(actuators, _TILTS),
        **vectors,
    )


# --- reading a ULog (.ulg) ------------------------------------------------------------------------------

_ULOG_READ = ("vehicle_local_position", "vehicle_local_position_groundtruth", "vehicle_attitude",
              "vehicle_attitude_groundtruth", "vehicle_angular_velocity", "vehicle_angular_velocity_groundtruth",
              "vehicle_local_position_setpoint", "vehicle_attitude_setpoint", "vehicle_rates_setpoint",
              "actuator_outputs", "vehicle_status", *ulog.OWN_TOPICS)
_MOTOR_OUTPUTS, _TILT_OUTPUTS = 0, 1   # the actuator_outputs instances (telemetry/ulog.py)


def is_ulog(path: str | Path) -> bool:
    """A .ulg by its first bytes (ULog's magic), whatever its name."""
    try:
        with open(path, "rb") as f:
            return f.read(len(ulog.MAGIC)) == ulog.MAGIC
    except OSError:
        return False


def _open_ulog(path: Path, topics=_ULOG_READ):
    from pyulog import ULog  # noqa: PLC0415 - only a .ulg needs it
    from pyulog.core import ULogException  # noqa: PLC0415

    if not path.is_file():
        raise FileNotFoundError(f"no such ULog: {path}")
    try:
        with contextlib.redirect_stdout(io.StringIO()):   # pyulog prints what log_problems tells
            return ULog(str(path), list(topics), disable_str_exceptions=True)
    except ULogException as e:
        raise ValueError(f"{path}: not a readable ULog ({e})") from None


def log_format(path: str | Path) -> str:
    """"ulog" for a ULog (by its magic), else "tlog"; a file named .ulg without the magic is a ValueError
    (not a .tlog to try)."""
    if is_ulog(path):
        return "ulog"
    if Path(path).suffix.lower() == ".ulg" and Path(path).is_file():
        raise ValueError(f"{path} is not a ULog: it does not start with the ULog header"
                         + (" (it is empty)" if Path(path).stat().st_size == 0 else ""))
    return "tlog"


def _ulog_series(u, topic: str, names: list[str], multi_id: int = 0) -> _Series | None:
    found = [d for d in u.data_list if d.name == topic and d.multi_id == multi_id]
    if not found or any(n not in found[0].data for n in names):
        return None
    d = found[0].data
    t = d["timestamp"].astype(float)
    order = np.argsort(t, kind="stable")
    return _Series(t[order], np.stack([d[n].astype(float) for n in names], axis=1)[order])


def _xyz(field: str) -> list[str]:
    return [f"{field}[{i}]" for i in range(3)]


def _ulog_system_id(u) -> int | None:
    status = [d for d in u.data_list if d.name == "vehicle_status" and "system_id" in d.data]
    return int(status[0].data["system_id"][0]) if status and len(status[0].data["system_id"]) else None


def read_ulog(path: str | Path, system_id: int | None = None) -> FlightData:
    """The flight in a ULog, on the time base of vehicle_local_position_groundtruth (what LOCAL_POSITION_NED
    of the .tlog carries; vehicle_local_position where a log has no ground truth, as a real vehicle's).
    The motor speeds and tilts are actuator_outputs instances 0 and 1 as tiltsitl writes them (rad/s, rad).
    A ULog holds one vehicle: ``system_id``, when given, must be its vehicle_status.system_id."""
    path = Path(path)
    u = _open_ulog(path)
    own = _ulog_system_id(u)
    if system_id is not None and own is not None and own != system_id:
        raise ValueError(f"{path} is the log of system {own}, not {system_id} (a ULog holds one vehicle)")
    pos = ["x", "y", "z", "vx", "vy", "vz"]
    local = _ulog_series(u, "vehicle_local_position_groundtruth", pos) or _ulog_series(u, "vehicle_local_position", pos)
    if local is None:
        raise ValueError(f"{path}: no vehicle_local_position in it (a ULog without data, or cut short before any)")
    quat = [f"q[{i}]" for i in range(4)]
    att = _ulog_series(u, "vehicle_attitude_groundtruth", quat) or _ulog_series(u, "vehicle_attitude", quat)
    if att is None:
        raise ValueError(f"{path}: no vehicle_attitude")
    rates = (_ulog_series(u, "vehicle_angular_velocity_groundtruth", _xyz("xyz"))
             or _ulog_series(u, "vehicle_angular_velocity", _xyz("xyz")))
    base = local.time_us
    hold = lambda s: _hold(s, base)  # noqa: E731
    pos_sp = hold(_ulog_series(u, "vehicle_local_position_setpoint", pos))
    outputs = [f"output[{i}]" for i in range(4)]
    vectors = {column: hold(_ulog_series(u, topic, _xyz(field))) for column, (topic, field) in ulog.COLUMN_TOPIC.items()}
    part = lambda a, s: None if a is None else a[:, s]  # noqa: E731
    return FlightData(
        time_s=base / _US_PER_S, pos_ned_m=local.values[:, :3], vel_ned_m_s=local.values[:, 3:],
        quat=hold(att), omega_frd_rad_s=hold(rates),
        pos_sp_ned_m=part(pos_sp, slice(0, 3)), vel_sp_ned_m_s=part(pos_sp, slice(3, 6)),
        quat_sp=hold(_ulog_series(u, "vehicle_attitude_setpoint", [f"q_d[{i}]" for i in range(4)])),
        omega_sp_frd_rad_s=hold(_ulog_series(u, "vehicle_rates_setpoint", ["roll", "pitch", "yaw"])),
        motor_rad_s=hold(_ulog_series(u, "actuator_outputs", outputs, _MOTOR_OUTPUTS)),
        tilt_rad=hold(_ulog_series(u, "actuator_outputs", outputs, _TILT_OUTPUTS)),
        **vectors,
    )


def ulog_vehicle(path: str | Path) -> dict[int, dict[str, float]]:
    """The one vehicle of a ULog: its system id (vehicle_status; 1 without) -> its parameters as the log
    last shows them (the initial ones, then each change)."""
    u = _open_ulog(Path(path), ("vehicle_status",))
    params = dict(u.initial_parameters)
    for _, name, value in u.changed_parameters:
        params[name] = value
    return {_ulog_system_id(u) or 1: {k: float(v) for k, v in params.items()}}


def ulog_texts(path: str | Path) -> list[str]:
    """The logged strings of a ULog, in file order."""
    return [m.message for m in _open_ulog(Path(path), ()).logged_messages]


def log_problems(path: str | Path) -> list[str]:
    """What is wrong with a ULog (cut short, damaged; pyulog's corruption flag): empty for a whole one,
    and for a .tlog (its reader skips damaged records and reads around them)."""
    if log_format(path) != "ulog":
        return []
    found = ulog.scan(path).problems
    if not found and _open_ulog(Path(path), ()).file_corruption:
        found.append("pyulog found damaged data in it (the readable part is used)")
    return found


def read_log(path: str | Path, system_id: int = 1,
             component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> FlightData:
    """``read_ulog`` for a ULog (by its magic), else ``read_tlog``."""
    return read_ulog(path, system_id) if log_format(path) == "ulog" else read_tlog(path, system_id, component_id)


def log_vehicles(path: str | Path, component_id: int = mavlink.MAV_COMP_ID_AUTOPILOT1) -> dict[int, dict[str, float]]:
    """``ulog_vehicle`` for a ULog, else ``vehicles``."""
    return ulog_vehicle(path) if log_format(path) == "ulog" else vehicles(path, component_id)
