"""Offboard setpoints: SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET -> targets -> SETPOINT rows.

The vehicle is fully actuated, so the two messages are held independently (docs/mavlink.md, "the
fully actuated rule"): a ``PositionTarget`` drives the position loop until the next one replaces it,
an ``AttitudeTarget`` drives the attitude loop while its stream is alive; without one the attitude is
level with the position target's yaw. ``setpoint_row`` writes the pair as one row of ``layout.SETPOINT``.

The force of a SET_ATTITUDE_TARGET is chosen by what the client streams (docs/mavlink.md, Setpoints):

* ``thrust_body`` with THRUST_BODY_SET in the type_mask (PX4's fully actuated setpoint): a body-frame
  force held with the attitude, replacing the position target (``thrust_body_target``);
* else, while SET_POSITION_TARGET_* arrive (within COM_OF_LOSS_T), or with THROTTLE_IGNORE set: the
  scalar thrust is ignored and the position loop owns the force (the fully actuated rule);
* else the scalar thrust flies as PX4's multicopter attitude offboard: a collective force along -z of
  the attitude target's body, thrust / MPC_THR_HOVER times the weight (``scalar_thrust_target``), so the
  vehicle climbs above MPC_THR_HOVER, holds at it, and a tilt accelerates it sideways.

SET_POSITION_TARGET_GLOBAL_INT is read as the local target it names (``global_as_local``).

A message that names no usable target raises ``SetpointError`` naming the field at fault (``field``)
and nothing is changed: a NaN or infinite value the type_mask does not ignore, a value beyond the
sanity envelope below, an attitude quaternion that is zero or not of unit length (MAX_QUAT_NORM_ERROR;
in rate mode, type_mask ATTITUDE_IGNORE, q is not looked at: MAVSDK sends [0, 0, 0, 0]), a frame or
type_mask combination that is not supported. (The geofence is checked by ``geofence``.)

Everything here is pure: messages and the vehicle's state in, frozen dataclasses and arrays out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base.geodesy import Home, geodetic_to_ned
from tiltsitl.base.layout import (
    ATT_MODE_ATTITUDE,
    ATT_MODE_RATES,
    POS_MODE_ACCELERATION,
    POS_MODE_POSITION,
    POS_MODE_VELOCITY,
    SETPOINT,
)
from tiltsitl.base.math3d import quat_from_euler, rotate
from tiltsitl.mavlink import wire
from tiltsitl.mavlink.plan_item import HOME_OR_MSL_FRAMES

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)
NAN3: Vec3 = (math.nan, math.nan, math.nan)
IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)
MIN_QUAT_NORM = 1e-6         # a quaternion shorter than this names no attitude
MAX_QUAT_NORM_ERROR = 0.05   # |norm(q) - 1| beyond this is not an attitude but a mistake (refused)
# Sanity envelope of a target: beyond it a number is a mistake, not a setpoint (it is refused).
MAX_DISTANCE_M = 1e4
MAX_SPEED_M_S = 100.0
MAX_ACCELERATION_M_S2 = 100.0
MAX_RATE_RAD_S = 100.0

_POS_IGNORE = wire.mask_of(wire.POS_IGNORE)
_VEL_IGNORE = wire.mask_of(wire.VEL_IGNORE)
_ACC_IGNORE = wire.mask_of(wire.ACC_IGNORE)

# Frames of SET_POSITION_TARGET_LOCAL_NED: is the position relative to the vehicle, and are the
# vectors turned by the vehicle's heading (PX4's reading of the body NED frames)?
_FRAMES: dict[int, tuple[bool, bool]] = {
    mavlink.MAV_FRAME_LOCAL_NED: (False, False),
    mavlink.MAV_FRAME_LOCAL_OFFSET_NED: (True, False),
    mavlink.MAV_FRAME_BODY_NED: (True, True),
    mavlink.MAV_FRAME_BODY_OFFSET_NED: (True, True),
}


class SetpointError(ValueError):
    """A setpoint message that names no usable target; the text says why, ``field`` names the
    message field at fault (e.g. "x", "q", "type_mask")."""

    def __init__(self, text: str, field: str = ""):
        super().__init__(text)
        self.field = field


@dataclass(frozen=True)
class PositionTarget:
    """What the position loop tracks: ``pos_mode`` (layout.POS_MODE_*) with the position (NaN unless
    POSITION), velocity and acceleration (the commanded value or its feed-forward, world NED), and the
    heading: ``yaw_rad`` at ``time_s`` turning at ``yaw_rate_rad_s``."""

    pos_mode: int
    pos_ned_m: Vec3
    vel_ned_m_s: Vec3
    acc_ned_m_s2: Vec3
    yaw_rad: float
    yaw_rate_rad_s: float
    time_s: float

    def yaw_at(self, time_s: float) -> float:
        return self.yaw_rad + self.yaw_rate_rad_s * (time_s - self.time_s)


@dataclass(frozen=True)
class AttitudeTarget:
    """What the attitude loop tracks: ``att_mode`` (layout.ATT_MODE_*), the attitude (unit, body to
    world; unused in rate mode) and the body rates (the command in rate mode, else feed-forward)."""

    att_mode: int
    quat: Quat
    omega_frd_rad_s: Vec3
    time_s: float


def hold(pos_ned_m, yaw_rad: float, time_s: float) -> PositionTarget:
    """Stay at ``pos_ned_m`` with heading ``yaw_rad``."""
    return PositionTarget(POS_MODE_POSITION, _vec3(pos_ned_m), ZERO3, ZERO3, float(yaw_rad), 0.0, time_s)


def yaw_of(quat) -> float:
    """ZYX yaw (rad) of a unit quaternion [w, x, y, z]."""
    w, x, y, z = quat
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def decode_position_target(msg, time_s: float, pos_ned_m, heading_rad: float, yaw_now_rad: float) -> PositionTarget:
    """SET_POSITION_TARGET_LOCAL_NED -> PositionTarget, received at ``time_s`` by a vehicle at
    ``pos_ned_m`` heading ``heading_rad``; ``yaw_now_rad`` is the yaw target in force (kept when the
    message ignores the yaw). Position given: position mode, velocity and acceleration feed-forward;
    else velocity given: velocity mode; else acceleration mode. Raises SetpointError."""
    mask = int(msg.type_mask)
    if mask & mavlink.POSITION_TARGET_TYPEMASK_FORCE_SET:
        raise SetpointError("force setpoints (type_mask FORCE_SET) are not supported", "type_mask")
    frame = _FRAMES.get(int(msg.coordinate_frame))
    if frame is None:
        raise SetpointError(f"coordinate_frame {msg.coordinate_frame} is not supported "
                            "(LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED are)", "coordinate_frame")
    relative, heading_frame = frame
    pos = _group(msg, mask, _POS_IGNORE, ("x", "y", "z"), "position", MAX_DISTANCE_M, "m")
    vel = _group(msg, mask, _VEL_IGNORE, ("vx", "vy", "vz"), "velocity", MAX_SPEED_M_S, "m/s")
    acc = _group(msg, mask, _ACC_IGNORE, ("afx", "afy", "afz"), "acceleration", MAX_ACCELERATION_M_S2, "m/s^2")
    if heading_frame:
        pos, vel, acc = (None if v is None else rotate_yaw(v, heading_rad) for v in (pos, vel, acc))
    if pos is not None and relative:
        pos = tuple(p + q for p, q in zip(pos, _vec3(pos_ned_m)))
        for name, v in zip("xyz", pos):
            if abs(v) > MAX_DISTANCE_M:
                raise SetpointError(f"{name} ends at {v:g} m, beyond the sanity limit {MAX_DISTANCE_M:g} m of home",
                                    name)
    yaw, yaw_rate = _heading(mask, msg.yaw, msg.yaw_rate, yaw_now_rad)
    if pos is not None:
        mode = POS_MODE_POSITION
    elif vel is not None:
        mode, pos = POS_MODE_VELOCITY, NAN3
    elif acc is not None:
        mode, pos = POS_MODE_ACCELERATION, NAN3
    else:
        raise SetpointError(f"type_mask {mask} ignores position, velocity and acceleration", "type_mask")
    return PositionTarget(mode, pos, vel or ZERO3, acc or ZERO3, yaw, yaw_rate, time_s)


@dataclass(frozen=True)
class LocalView:
    """A SET_POSITION_TARGET_GLOBAL_INT read as the SET_POSITION_TARGET_LOCAL_NED it means (the fields
    ``decode_position_target`` reads), its place turned into local NED."""

    type_mask: int
    coordinate_frame: int
    x: float
    y: float
    z: float
    vx: float
    vy: float
    vz: float
    afx: float
    afy: float
    afz: float
    yaw: float
    yaw_rate: float


def global_as_local(msg, home: Home) -> LocalView:
    """SET_POSITION_TARGET_GLOBAL_INT -> LocalView in LOCAL_NED about ``home``, with the conversion that
    GLOBAL_POSITION_INT uses the other way. Frames GLOBAL(_INT): alt above mean sea level; GLOBAL_RELATIVE_ALT
    (_INT): above home. Raises SetpointError for another frame or a latitude/longitude out of range."""
    relative = HOME_OR_MSL_FRAMES.get(int(msg.coordinate_frame))
    if relative is None:
        raise SetpointError(f"coordinate_frame {msg.coordinate_frame} is not supported (GLOBAL_INT, "
                            "GLOBAL_RELATIVE_ALT_INT are)", "coordinate_frame")
    lat, lon = msg.lat_int / 1e7, msg.lon_int / 1e7
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise SetpointError(f"lat_int/lon_int {lat:g}, {lon:g} deg out of range", "lat_int")
    alt = _finite(msg.alt, "alt") if not int(msg.type_mask) & mavlink.POSITION_TARGET_TYPEMASK_Z_IGNORE else 0.0
    n, e, d = geodetic_to_ned(lat, lon, home.alt_m + alt if relative else alt, home)
    return LocalView(int(msg.type_mask), mavlink.MAV_FRAME_LOCAL_NED, float(n), float(e), float(d), msg.vx, msg.vy,
                     msg.vz, msg.afx, msg.afy, msg.afz, msg.yaw, msg.yaw_rate)


def thrust_body_target(msg, attitude: AttitudeTarget, quat_now, time_s: float, mass_kg: float, gravity_m_s2: float,
                       max_thrust_n: float, yaw_rad: float) -> PositionTarget | None:
    """SET_ATTITUDE_TARGET with THRUST_BODY_SET in its type_mask: ``thrust_body`` (PX4's normalised body
    thrust, -1..1 per axis, x ``max_thrust_n``) as a body-frame force while the attitude is held; the
    world acceleration it makes (F_world / m + g) replaces the position target. The body is the attitude
    target's (in rate mode, the vehicle's own ``quat_now``). None without the bit."""
    if not int(msg.type_mask) & wire.THRUST_BODY_SET:
        return None
    tb = wire.thrust_body(msg)
    for i, v in enumerate(tb):
        if not (math.isfinite(v) and abs(v) <= 1.0):
            raise SetpointError(f"thrust_body[{i}] {v:g} is not within -1..1", "thrust_body")
    q = attitude.quat if attitude.att_mode == ATT_MODE_ATTITUDE else tuple(float(c) for c in quat_now)
    force = rotate(np.asarray(q, dtype=float), np.asarray(tb, dtype=float) * max_thrust_n)
    acc = (force[0] / mass_kg, force[1] / mass_kg, force[2] / mass_kg + gravity_m_s2)
    return PositionTarget(POS_MODE_ACCELERATION, NAN3, ZERO3, tuple(float(a) for a in acc), float(yaw_rad), 0.0,
                          time_s)


def scalar_thrust_target(msg, attitude: AttitudeTarget, quat_now, time_s: float, hover_thrust: float,
                         gravity_m_s2: float, yaw_rad: float) -> PositionTarget | None:
    """SET_ATTITUDE_TARGET's scalar ``thrust`` (0..1) as PX4's multicopter attitude offboard flies it
    (mavlink_receiver.cpp fills thrust_body[2] = -thrust): a force along -z of the body, where
    ``hover_thrust`` (MPC_THR_HOVER) carries the weight m g, linear in the thrust, as the world
    acceleration it makes, R(q) (0, 0, -g thrust / hover) + g e_3, replacing the position target. The
    body is the attitude target's (in rate mode, the vehicle's own ``quat_now``). None with THROTTLE_IGNORE
    (PX4 would fly that with zero thrust; here the position loop keeps the force)."""
    if int(msg.type_mask) & mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE:
        return None
    thrust = _finite(msg.thrust, "thrust")
    if not 0.0 <= thrust <= 1.0:
        raise SetpointError(f"thrust {thrust:g} is not within 0..1", "thrust")
    q = attitude.quat if attitude.att_mode == ATT_MODE_ATTITUDE else tuple(float(c) for c in quat_now)
    acc = rotate(np.asarray(q, dtype=float), np.array([0.0, 0.0, -gravity_m_s2 * thrust / hover_thrust]))
    return PositionTarget(POS_MODE_ACCELERATION, NAN3, ZERO3, (float(acc[0]), float(acc[1]),
                          float(acc[2]) + gravity_m_s2), float(yaw_rad), 0.0, time_s)


def decode_attitude_target(msg, time_s: float) -> AttitudeTarget:
    """SET_ATTITUDE_TARGET -> AttitudeTarget. ATTITUDE_IGNORE set: rate mode, and ``q`` is not looked
    at (MAVSDK sends [0, 0, 0, 0]); else q (normalised) with the rates not ignored as feed-forward.
    The thrust is read apart (``scalar_thrust_target``). Raises SetpointError."""
    mask = int(msg.type_mask)
    rates = tuple(0.0 if mask & bit else _bounded(getattr(msg, name), name, MAX_RATE_RAD_S, "rad/s")
                  for bit, name in zip(wire.RATE_IGNORE, ("body_roll_rate", "body_pitch_rate", "body_yaw_rate")))
    if mask & mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE:
        if all(mask & bit for bit in wire.RATE_IGNORE):
            raise SetpointError(f"type_mask {mask} ignores both the attitude and the body rates", "type_mask")
        return AttitudeTarget(ATT_MODE_RATES, IDENTITY, rates, time_s)
    q = [_finite(v, f"q[{i}]", "q") for i, v in enumerate(msg.q)]
    norm = math.sqrt(sum(v * v for v in q))
    if norm < MIN_QUAT_NORM:
        raise SetpointError("q is zero (set ATTITUDE_IGNORE in type_mask to command body rates)", "q")
    if abs(norm - 1.0) > MAX_QUAT_NORM_ERROR:
        raise SetpointError(f"q has norm {norm:.4g}, not 1 (within {MAX_QUAT_NORM_ERROR:g})", "q")
    return AttitudeTarget(ATT_MODE_ATTITUDE, tuple(v / norm for v in q), rates, time_s)


def decode_exact(row, time_s: float) -> tuple[PositionTarget, AttitudeTarget]:
    """An exact setpoint's SETPOINT row (``wire.exact_setpoint``: float64, as a headless run's reference has
    it) -> the (PositionTarget, AttitudeTarget) it stands for, its values unrounded and the quaternion not
    normalised again (a lockstep flight sends one a control step: checked in a few array operations).
    Checked as the float32 setpoints are: known modes, finite values within the sanity envelope, a unit
    quaternion in attitude mode. Raises SetpointError."""
    r = np.asarray(row, dtype=float)
    if r.shape != (SETPOINT.size,):
        raise SetpointError(f"an exact setpoint has {SETPOINT.size} values, got {r.size}", "payload")
    pos_mode, att_mode = r[SETPOINT.pos_mode], r[SETPOINT.att_mode]
    if pos_mode not in (POS_MODE_POSITION, POS_MODE_VELOCITY, POS_MODE_ACCELERATION):
        raise SetpointError(f"pos_mode {pos_mode:g} is not 0 (position), 1 (velocity) or 2 (acceleration)", "pos_mode")
    if att_mode not in (ATT_MODE_ATTITUDE, ATT_MODE_RATES):
        raise SetpointError(f"att_mode {att_mode:g} is not 0 (attitude) or 1 (rates)", "att_mode")
    first = 0 if pos_mode == POS_MODE_POSITION else SETPOINT.vel_ned_m_s   # no position in the other modes
    values = r[first:SETPOINT.pos_mode]
    if not np.all(np.isfinite(values)):
        bad = first + int(np.flatnonzero(~np.isfinite(values))[0])
        raise SetpointError(f"{_EXACT_NAMES[bad]} is {r[bad]}", _EXACT_NAMES[bad])
    over = first + np.flatnonzero(np.abs(values) > _EXACT_LIMITS[first:])
    if over.size:
        i = int(over[0])
        raise SetpointError(f"{_EXACT_NAMES[i]} {r[i]:g} is beyond the sanity limit {_EXACT_LIMITS[i]:g}", _EXACT_NAMES[i])
    q = r[SETPOINT["quat"]]
    norm = math.sqrt(float(q @ q))
    if att_mode == ATT_MODE_ATTITUDE and abs(norm - 1.0) > MAX_QUAT_NORM_ERROR:
        raise SetpointError(f"quat has norm {norm:.4g}, not 1 (within {MAX_QUAT_NORM_ERROR:g})", "quat")
    p, v, a, w = (tuple(r[SETPOINT[k]].tolist()) for k in ("pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2", "omega_frd_rad_s"))
    qt = tuple(q.tolist())
    position = PositionTarget(int(pos_mode), p if pos_mode == POS_MODE_POSITION else NAN3, v, a, yaw_of(qt), 0.0, time_s)
    return position, AttitudeTarget(int(att_mode), qt, w, time_s)


def _exact_fields() -> tuple[list[str], np.ndarray]:
    """Names (``pos_ned_m[0]``, ...) and sanity limits of the SETPOINT columns before pos_mode."""
    limits = {"pos_ned_m": MAX_DISTANCE_M, "vel_ned_m_s": MAX_SPEED_M_S, "acc_ned_m_s2": MAX_ACCELERATION_M_S2,
              "quat": np.inf, "omega_frd_rad_s": MAX_RATE_RAD_S, "omega_dot_rad_s2": np.inf}
    names, lims = [], []
    for name, limit in limits.items():
        n = SETPOINT[name].stop - SETPOINT[name].start
        names += [f"{name}[{i}]" for i in range(n)]
        lims += [limit] * n
    assert len(names) == SETPOINT.pos_mode, "the SETPOINT layout changed: name its new columns here"
    return names, np.array(lims)


_EXACT_NAMES, _EXACT_LIMITS = _exact_fields()


def level(position: PositionTarget, time_s: float) -> AttitudeTarget:
    """Level attitude with the position target's yaw at ``time_s``, its yaw rate as feed-forward."""
    return AttitudeTarget(ATT_MODE_ATTITUDE, quat_from_euler(0.0, 0.0, position.yaw_at(time_s)),
                          (0.0, 0.0, position.yaw_rate_rad_s), time_s)


def setpoint_row(position: PositionTarget, attitude: AttitudeTarget | None, time_s: float,
                 row: np.ndarray | None = None) -> np.ndarray:
    """One SETPOINT row (written into ``row`` if given): the position target, and the attitude target
    or, when None, ``level(position, time_s)``."""
    att = attitude if attitude is not None else level(position, time_s)
    row = np.zeros(SETPOINT.size) if row is None else row
    row[SETPOINT["pos_ned_m"]] = position.pos_ned_m
    row[SETPOINT["vel_ned_m_s"]] = position.vel_ned_m_s
    row[SETPOINT["acc_ned_m_s2"]] = position.acc_ned_m_s2
    row[SETPOINT["quat"]] = att.quat
    row[SETPOINT["omega_frd_rad_s"]] = att.omega_frd_rad_s
    row[SETPOINT["omega_dot_rad_s2"]] = ZERO3
    row[SETPOINT.pos_mode] = position.pos_mode
    row[SETPOINT.att_mode] = att.att_mode
    return row


def rotate_yaw(v, yaw_rad: float) -> Vec3:
    """Turn a vector of the heading frame (x forward, y right, z down) into world NED."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return (c * v[0] - s * v[1], s * v[0] + c * v[1], float(v[2]))


def _heading(mask: int, yaw, yaw_rate, yaw_now_rad: float) -> tuple[float, float]:
    """(yaw, yaw rate) of a position target; the yaw wrapped into [-pi, pi]."""
    use_yaw = not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_IGNORE
    use_rate = not mask & mavlink.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
    rate = _bounded(yaw_rate, "yaw_rate", MAX_RATE_RAD_S, "rad/s") if use_rate else 0.0
    yaw = _finite(yaw, "yaw") if use_yaw else float(yaw_now_rad)
    return math.remainder(yaw, math.tau), rate


def _group(msg, mask: int, bits: int, names: tuple[str, str, str], what: str, limit: float,
           unit: str) -> Vec3 | None:
    """The three fields ``names`` of one group of ``msg``, or None when the mask ignores them all."""
    ignored = mask & bits
    if ignored == bits:
        return None
    if ignored:
        raise SetpointError(f"type_mask {mask} ignores only some {what} components (all or none are supported)",
                            "type_mask")
    return tuple(_bounded(getattr(msg, name), name, limit, unit) for name in names)


def _bounded(value, name: str, limit: float, unit: str) -> float:
    v = _finite(value, name)
    if abs(v) > limit:
        raise SetpointError(f"{name} {v:g} {unit} is beyond the sanity limit {limit:g} {unit}", name)
    return v


def _finite(value, name: str, field: str | None = None) -> float:
    """``value`` as a float; SetpointError "x is NaN" when it is not finite (the type_mask uses it)."""
    v = float(value)
    if not math.isfinite(v):
        raise SetpointError(f"{name} is {'NaN' if math.isnan(v) else v}", field or name)
    return v


def _vec3(v) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))
