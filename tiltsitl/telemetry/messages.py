"""Telemetry: MAVLink 2 (common dialect) messages built from the core's output rows (``layout.OUT``).

Two forms of every message, computed by the same code:

* ``*_fields(rows, ...)``: vectorised, rows (R, OUT.size) -> {field name: array (R,) or (R, k)}, the
  values in the units and types the message carries. ``tiltsitl.telemetry.tlog`` encodes whole runs from these.
* ``local_position_ned(out, time_boot_ms)`` etc.: ONE row (OUT.size,) -> a pymavlink message object,
  for the SITL server to send.

Conventions (docs/frames.md, docs/mavlink.md): world NED, body FRD, quaternions scalar first (as MAVLink's
``q``), SI units (MAVLink's own where it fixes them: degE7, mm, cm/s, cdeg, PWM microseconds).
Setpoint columns that are NaN (not tracked in the current mode) are sent as NaN with the matching
"ignore" bits set in the message's type_mask.

The streams built from OUT rows are ``STREAMS`` (name -> message class and fields), one table for the
headless log (``tlog``) and the SITL (``stream_messages``); a headless run records them at
``DEFAULT_RATE_HZ``. DEBUG_VECT stands for the named vectors of ``DEBUG_VECTS`` (one message each per
sample). The messages PX4 SITL streams or answers on request (``PX4_STREAMS``: HIL_STATE_QUATERNION,
GPS_RAW_INT, SCALED_IMU, VFR_HUD, ODOMETRY, ALTITUDE) are built as PX4's ``mavlink/streams/*.hpp`` build
them, each from PX4's source of the value (the truth, the sensor model, the IMU, the estimate); a
headless log leaves them out. The accelerometer's messages take the ground's reaction into the
acceleration (``held_acceleration_ned``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Mapping

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from tiltsitl.base import noise
from tiltsitl.base.geodesy import Home, ned_to_geodetic
from tiltsitl.base.layout import OUT
from tiltsitl.base.math3d import euler_from_quat
from tiltsitl.base.params import ROW
from tiltsitl.mavlink import wire
from tiltsitl.plant import sensors

GRAVITY_M_S2 = 9.81            # default g of the specific force (docs/frames.md)
MAVLINK_VERSION = 3            # HEARTBEAT.mavlink_version (always 3 for MAVLink 1/2)
ACTUATOR_COUNT = 8             # motors 1-4, then tilt servos 1-4
PAYLOAD_OUTPUTS = range(ACTUATOR_COUNT + 1, 17)   # outputs 9-16: payloads (StreamContext.values, payload_key)
OUTPUTS_ACTIVE = "outputs_active"                 # StreamContext.values: ACTUATOR_OUTPUT_STATUS.active
PWM_MIN_US, PWM_MAX_US = 1000, 2000
UINT32_WRAP = 1 << 32
ONE_G_M_S2 = 9.80665           # PX4's CONSTANTS_ONE_G (src/lib/geo/geo.h): the g of a mG
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
# PX4 SITL's simulated GNSS receiver with a fix (src/modules/simulation/sensor_gps_sim/SensorGpsSim.cpp:
# fix_type 3, eph 0.9 m, epv 1.78 m, hdop 0.7, vdop 1.1, s_variance 0.4 m/s, satellites SIM_GPS_USED,
# default 10 in sensor_gps_sim/parameters.yaml), as src/modules/mavlink/streams/GPS_RAW_INT.hpp sends it: eph = hdop * 100, epv = vdop * 100,
# h_acc = eph in mm, v_acc = epv in mm, vel_acc = s_variance in mm/s; no heading (yaw 0)
GPS_FIX_TYPE = mavlink.GPS_FIX_TYPE_3D_FIX
GPS_EPH, GPS_EPV = 70, 110
GPS_H_ACC_MM, GPS_V_ACC_MM, GPS_VEL_ACC_MM_S = 900, 1780, 400
GPS_SATELLITES = 10
# What the GNSS stream reads from StreamContext.values (Autopilot's sensor values): the sensor model's
# position noise per control step (m, 0: the truth), its seed and noise index, the control rate (Hz)
GNSS_VALUES = ("gnss_sigma_m", "sens_seed", "noise_index", "ctl_rate_hz")
_GNSS_DRAW = 6   # the external position's first draw within a control step (plant/sensors.py, ``external``)

# DEBUG_VECT name -> the OUT column it carries. Frames: *_F of ESO/DIST/TDIST/CMD are world NED, LOST_F
# is body FRD; every *_M is body FRD. DEBUG_VECT (not DEBUG_FLOAT_ARRAY or NAMED_VALUE_FLOAT): every
# ground station plots a named x, y, z already, and a vector stays one message with one time stamp.
DEBUG_VECTS: dict[str, str] = {
    "ESO_F": "eso_force_ned_n",       # the observer's disturbance force estimate m xi_hat_2 (eq. 19)
    "ESO_M": "eso_moment_frd_nm",     # the observer's disturbance moment estimate J zeta_hat_2 (eq. 27)
    "DIST_F": "dist_force_ned_n",     # the simulated true disturbance force
    "DIST_M": "dist_moment_frd_nm",   # the simulated true disturbance moment
    "CMD_F": "cmd_force_ned_n",       # F_d of the position controller (eq. 17)
    "CMD_M": "cmd_moment_frd_nm",     # M_d of the attitude controller (eq. 25)
    "LOST_F": "lost_force_frd_n",     # requested minus applied force after saturation
    "LOST_M": "lost_moment_frd_nm",   # requested minus applied moment after saturation
    # the total disturbances the observers estimate (as ESO_F, ESO_M: m_nom xi_2, J_nom zeta_2): external +
    # mass/inertia mismatch + gyroscopic, from the plant's own rates of change
    "TDIST_F": "total_dist_force_ned_n",
    "TDIST_M": "total_dist_moment_frd_nm",
}

# OUT carries no acceleration, yaw or yaw-rate target (the attitude target is ATTITUDE_TARGET's).
_POS_TARGET_ALWAYS_IGNORED = wire.mask_of(wire.ACC_IGNORE) | wire.HEADING_IGNORE
IMU_FIELDS_UPDATED = (mavlink.HIGHRES_IMU_UPDATED_XACC | mavlink.HIGHRES_IMU_UPDATED_YACC
                      | mavlink.HIGHRES_IMU_UPDATED_ZACC | mavlink.HIGHRES_IMU_UPDATED_XGYRO
                      | mavlink.HIGHRES_IMU_UPDATED_YGYRO | mavlink.HIGHRES_IMU_UPDATED_ZGYRO)


# --- conversions ------------------------------------------------------------------------------

def boot_ms_of(time_s) -> np.ndarray:
    """Simulation time (s) -> time_boot_ms, rounded to the nearest millisecond (int64)."""
    return np.rint(np.asarray(time_s, dtype=float) * 1e3).astype(np.int64)


def usec_of(time_s) -> np.ndarray:
    """Simulation time (s) -> microseconds since boot, rounded (int64)."""
    return np.rint(np.asarray(time_s, dtype=float) * 1e6).astype(np.int64)


def world_to_body(quat, v_ned) -> np.ndarray:
    """R(q)^T v for arrays (..., 4), (..., 3): world NED vectors in the body FRD frame."""
    q = np.asarray(quat, dtype=float)
    v = np.asarray(v_ned, dtype=float)
    w, u = q[..., :1], -q[..., 1:]  # the conjugate rotates world -> body
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def held_acceleration_ned(acc_ned_m_s2, on_ground) -> np.ndarray:
    """The body's acceleration (world NED, m/s^2) with the ground's reaction. The core's
    ``OUT.acc_ned_m_s2`` is the free body's (rotors, gravity, disturbance: ``dynamics.derivative``), but
    the ground holds a vehicle that rests on it and is pushed into it (``OUT.on_ground``, a_z >= 0: the
    contact zeroes its velocity every step, ``dynamics.ground_contact``), so that one does not accelerate
    at all; one pulled up (a_z < 0) leaves the ground with the free acceleration."""
    a = np.asarray(acc_ned_m_s2, dtype=float)
    held = (np.asarray(on_ground, dtype=float) > 0.5) & (a[..., 2] >= 0.0)
    return np.where(held[..., None], 0.0, a)


def specific_force_frd(quat, acc_ned_m_s2, gravity_m_s2: float = GRAVITY_M_S2) -> np.ndarray:
    """What an accelerometer reads: R(q)^T (a - [0, 0, g]), body FRD (hover: [0, 0, -g])."""
    a = np.asarray(acc_ned_m_s2, dtype=float)
    return world_to_body(quat, a - np.array([0.0, 0.0, gravity_m_s2]))


def row_specific_force_frd(rows, gravity_m_s2: float = GRAVITY_M_S2) -> np.ndarray:
    """What the accelerometer of each OUT row reads: the specific force of the held acceleration (the
    ground's reaction in it: -g on body z at rest, level, on the ground)."""
    a = held_acceleration_ned(_col(rows, "acc_ned_m_s2"), rows[:, OUT.on_ground])
    return specific_force_frd(_col(rows, "quat"), a, gravity_m_s2)


def fixed(value, scale: float, lo: int, hi: int) -> np.ndarray:
    """value * scale rounded to the nearest whole number and clipped to [lo, hi] (an integer field)."""
    return np.clip(np.rint(np.asarray(value, dtype=float) * scale), lo, hi).astype(np.int64)


def heading_rad(quat) -> np.ndarray:
    """The yaw of a body FRD -> NED quaternion (rad, -pi..pi)."""
    return euler_from_quat(np.asarray(quat, dtype=float))[..., 2]


def pwm_of(value, lo: float, hi: float) -> np.ndarray:
    """Linear map of [lo, hi] onto PWM [1000, 2000] us, rounded, clipped; NaN -> 0 (no output)."""
    v = np.asarray(value, dtype=float)
    pwm = PWM_MIN_US + (PWM_MAX_US - PWM_MIN_US) * (v - lo) / (hi - lo)
    pwm = np.clip(np.rint(np.nan_to_num(pwm, nan=0.0)), PWM_MIN_US, PWM_MAX_US)
    return np.where(np.isnan(v), 0, pwm).astype(np.int64)


def array_length(cls, field: str) -> int:
    """The length of an array field of a pymavlink message class (0 for a scalar)."""
    return dict(zip(cls.ordered_fieldnames, cls.array_lengths))[field]


def _bits(masks, flags) -> np.ndarray:
    """OR of flags[k] where masks[..., k] is true."""
    return np.sum(np.asarray(masks, dtype=np.int64) * np.asarray(flags, dtype=np.int64), axis=-1)


def _col(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[:, OUT[name]]


def _n(rows) -> int:
    return rows.shape[0]


def _full(rows, value) -> np.ndarray:
    return np.full(_n(rows), value)


# --- vectorised field builders: rows (R, OUT.size) -> {field: array} ------------------------------

def heartbeat_fields(n: int, armed, custom_mode, system_status) -> dict[str, np.ndarray]:
    """HEARTBEAT of a PX4 quadrotor; armed, custom_mode, system_status scalars or arrays (n,)."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | np.where(
        np.asarray(armed, dtype=bool), mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 0)
    return {
        "type": np.full(n, mavlink.MAV_TYPE_QUADROTOR),
        "autopilot": np.full(n, mavlink.MAV_AUTOPILOT_PX4),
        "base_mode": np.broadcast_to(base, (n,)),
        "custom_mode": np.broadcast_to(np.asarray(custom_mode, dtype=np.int64), (n,)),
        "system_status": np.broadcast_to(np.asarray(system_status, dtype=np.int64), (n,)),
        "mavlink_version": np.full(n, MAVLINK_VERSION),
    }


def local_position_ned_fields(rows, time_boot_ms) -> dict[str, np.ndarray]:
    p, v = _col(rows, "pos_ned_m"), _col(rows, "vel_ned_m_s")
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)),
            "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2]}


def attitude_fields(rows, time_boot_ms) -> dict[str, np.ndarray]:
    e, w = euler_from_quat(_col(rows, "quat")), _col(rows, "omega_frd_rad_s")
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)),
            "roll": e[:, 0], "pitch": e[:, 1], "yaw": e[:, 2],
            "rollspeed": w[:, 0], "pitchspeed": w[:, 1], "yawspeed": w[:, 2]}


def attitude_quaternion_fields(rows, time_boot_ms) -> dict[str, np.ndarray]:
    q, w = _col(rows, "quat"), _col(rows, "omega_frd_rad_s")
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)),
            "q1": q[:, 0], "q2": q[:, 1], "q3": q[:, 2], "q4": q[:, 3],
            "rollspeed": w[:, 0], "pitchspeed": w[:, 1], "yawspeed": w[:, 2],
            "repr_offset_q": np.zeros((_n(rows), 4))}


def position_target_local_ned_fields(rows, time_boot_ms) -> dict[str, np.ndarray]:
    p, v = _col(rows, "sp_pos_ned_m"), _col(rows, "sp_vel_ned_m_s")
    mask = _bits(np.isnan(p), wire.POS_IGNORE) | _bits(np.isnan(v), wire.VEL_IGNORE) | _POS_TARGET_ALWAYS_IGNORED
    nan = _full(rows, np.nan)
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)),
            "coordinate_frame": _full(rows, mavlink.MAV_FRAME_LOCAL_NED), "type_mask": mask,
            "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "vx": v[:, 0], "vy": v[:, 1], "vz": v[:, 2],
            "afx": nan, "afy": nan, "afz": nan, "yaw": nan, "yaw_rate": nan}


def attitude_target_fields(rows, time_boot_ms) -> dict[str, np.ndarray]:
    q, w = _col(rows, "sp_quat"), _col(rows, "sp_omega_frd_rad_s")
    mask = (np.where(np.isnan(q).any(axis=1), mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE, 0)
            | _bits(np.isnan(w), wire.RATE_IGNORE) | mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)), "type_mask": mask, "q": q,
            "body_roll_rate": w[:, 0], "body_pitch_rate": w[:, 1], "body_yaw_rate": w[:, 2],
            "thrust": _full(rows, 0.0)}


def payload_key(output: int, pwm: bool = False) -> str:
    """The StreamContext.values name of payload output ``output`` (9..16): its value (-1..1, NaN: none),
    or with ``pwm`` its PWM (us); ``sitl/flight/payload.py`` computes both, for the outputs with a function
    (a disabled output has no entry and shows 0)."""
    return f"output{output}_us" if pwm else f"output{output}"


def _payload(rows, values: Mapping, pwm: bool) -> dict[int, np.ndarray]:
    """The payload outputs ``values`` carries, each an array (R,) (a swarm's rows have one value each)."""
    return {k: np.broadcast_to(np.asarray(values[payload_key(k, pwm)], dtype=float), (_n(rows),))
            for k in PAYLOAD_OUTPUTS if payload_key(k, pwm) in values}


def actuator_output_status_fields(rows, time_usec,
                                  values: Mapping = {}) -> dict[str, np.ndarray]:   # noqa: B006 - read only
    """actuator[0..3] motor speeds (rad/s), [4..7] tilt angles (rad), [8..15] the payload outputs 9-16
    (-1..1, NaN: a function but no value; 0 when disabled or absent from ``values``); active: the outputs
    up to the last with a function (``values``' OUTPUTS_ACTIVE, else 8)."""
    act = np.zeros((_n(rows), array_length(mavlink.MAVLink_actuator_output_status_message, "actuator")))
    act[:, :4] = _col(rows, "motor_rad_s")
    act[:, 4:ACTUATOR_COUNT] = _col(rows, "tilt_rad")
    payload = _payload(rows, values, False)
    for k, v in payload.items():
        act[:, k - 1] = v
    active = np.broadcast_to(np.asarray(values.get(OUTPUTS_ACTIVE, ACTUATOR_COUNT), dtype=np.int64), (_n(rows),))
    return {"time_usec": np.broadcast_to(time_usec, (_n(rows),)), "active": active, "actuator": act}


def servo_output_raw_fields(rows, time_usec, motor_max_rad_s: float,
                            values: Mapping = {}) -> dict[str, np.ndarray]:   # noqa: B006 - read only
    """Channels 1-4: motor k as PWM 1000 + 1000 n_k / n_max (0 rad/s -> 1000 us, n_max -> 2000 us);
    channels 5-8: tilt k as PWM 1500 + 500 alpha_k / pi (-pi -> 1000 us, 0 -> 1500 us, +pi -> 2000 us).
    Rounded to whole microseconds and clipped to [1000, 2000]; time_usec wraps at 2^32 (uint32).
    Channels 9-16: the payload outputs' PWM as ``values`` has it (0 when disabled or absent)."""
    motors = pwm_of(_col(rows, "motor_rad_s"), 0.0, motor_max_rad_s)
    tilts = pwm_of(_col(rows, "tilt_rad"), -math.pi, math.pi)
    f = {"time_usec": np.broadcast_to(np.asarray(time_usec, dtype=np.int64) % UINT32_WRAP, (_n(rows),)),
         "port": _full(rows, 0)}
    for k in range(4):
        f[f"servo{k + 1}_raw"] = motors[:, k]
        f[f"servo{k + 5}_raw"] = tilts[:, k]
    payload = _payload(rows, values, True)
    for k in PAYLOAD_OUTPUTS:
        f[f"servo{k}_raw"] = payload[k].astype(np.int64) if k in payload else _full(rows, 0)
    return f


def highres_imu_fields(rows, time_usec, gravity_m_s2: float = GRAVITY_M_S2) -> dict[str, np.ndarray]:
    """Ideal IMU: accelerometer = specific force in FRD with the ground's reaction (row_specific_force_frd),
    gyro = omega; no magnetometer, barometer or temperature (fields_updated says so, their values are 0)."""
    a = row_specific_force_frd(rows, gravity_m_s2)
    w = _col(rows, "omega_frd_rad_s")
    zero = _full(rows, 0.0)
    return {"time_usec": np.broadcast_to(time_usec, (_n(rows),)),
            "xacc": a[:, 0], "yacc": a[:, 1], "zacc": a[:, 2], "xgyro": w[:, 0], "ygyro": w[:, 1], "zgyro": w[:, 2],
            "xmag": zero, "ymag": zero, "zmag": zero, "abs_pressure": zero, "diff_pressure": zero,
            "pressure_alt": zero, "temperature": zero, "fields_updated": _full(rows, IMU_FIELDS_UPDATED),
            "id": _full(rows, 0)}


def debug_vects_fields(rows, time_usec) -> dict[str, np.ndarray]:
    """Every DEBUG_VECT of DEBUG_VECTS for every row: R * len(DEBUG_VECTS) messages, row by row, in
    the order of DEBUG_VECTS within a row."""
    names = list(DEBUG_VECTS)
    v = np.stack([_col(rows, DEBUG_VECTS[name]) for name in names], axis=1).reshape(-1, 3)
    return {"name": np.tile(np.array([name.encode() for name in names], dtype="S10"), _n(rows)),
            "time_usec": np.repeat(np.broadcast_to(time_usec, (_n(rows),)), len(names)),
            "x": v[:, 0], "y": v[:, 1], "z": v[:, 2]}


def global_position_int_fields(rows, time_boot_ms, home: Home) -> dict[str, np.ndarray]:
    """lat/lon degE7, alt mm above MSL, relative_alt mm above home, velocity cm/s (NED), heading cdeg."""
    p, v = _col(rows, "pos_ned_m"), _col(rows, "vel_ned_m_s")
    lat, lon, alt = ned_to_geodetic(p, home)
    v_cm = np.clip(np.rint(v * 100.0), np.iinfo(np.int16).min, np.iinfo(np.int16).max).astype(np.int64)
    yaw_deg = np.degrees(euler_from_quat(_col(rows, "quat"))[:, 2])
    hdg = np.rint(np.mod(yaw_deg, 360.0) * 100.0).astype(np.int64) % 36000
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)),
            "lat": np.rint(lat * 1e7).astype(np.int64), "lon": np.rint(lon * 1e7).astype(np.int64),
            "alt": np.rint(alt * 1e3).astype(np.int64), "relative_alt": np.rint(-p[:, 2] * 1e3).astype(np.int64),
            "vx": v_cm[:, 0], "vy": v_cm[:, 1], "vz": v_cm[:, 2], "hdg": hdg}


# --- the messages PX4 SITL streams or answers on request, each from PX4's source of that value ------------
# (src/modules/mavlink/streams/*.hpp): the truth (HIL_STATE_QUATERNION: the simulator's groundtruth topics),
# the GNSS sensor (GPS_RAW_INT: sensor_gps), the IMU (SCALED_IMU: vehicle_imu), the estimator
# (VFR_HUD, ODOMETRY, ALTITUDE: vehicle_local_position / vehicle_odometry, here the est_* columns)

def hil_state_quaternion_fields(rows, time_usec, home: Home) -> dict[str, np.ndarray]:
    """The TRUE state (PX4 SITL: vehicle_*_groundtruth), whatever the sensors and the estimator see:
    attitude and body rates, lat/lon degE7 and alt mm above MSL (flat earth about home), velocity NED
    cm/s, airspeeds 0 (PX4 sends 0: no airspeed in a multicopter's groundtruth), and the acceleration NED
    (PX4's lpos.ax, ay, az, with the ground's reaction) in mG, the unit of the MAVLink fields."""
    p, v = _col(rows, "pos_ned_m"), _col(rows, "vel_ned_m_s")
    lat, lon, alt = ned_to_geodetic(p, home)
    a = held_acceleration_ned(_col(rows, "acc_ned_m_s2"), rows[:, OUT.on_ground])
    w, zero = _col(rows, "omega_frd_rad_s"), _full(rows, 0)
    a_mg = fixed(a, 1e3 / ONE_G_M_S2, INT16_MIN, INT16_MAX)
    v_cm = fixed(v, 100.0, INT16_MIN, INT16_MAX)
    return {"time_usec": np.broadcast_to(time_usec, (_n(rows),)), "attitude_quaternion": _col(rows, "quat"),
            "rollspeed": w[:, 0], "pitchspeed": w[:, 1], "yawspeed": w[:, 2],
            "lat": np.rint(lat * 1e7).astype(np.int64), "lon": np.rint(lon * 1e7).astype(np.int64),
            "alt": np.rint(alt * 1e3).astype(np.int64), "vx": v_cm[:, 0], "vy": v_cm[:, 1], "vz": v_cm[:, 2],
            "ind_airspeed": zero, "true_airspeed": zero, "xacc": a_mg[:, 0], "yacc": a_mg[:, 1], "zacc": a_mg[:, 2]}


def gnss_values(row) -> dict[str, float]:
    """``GNSS_VALUES`` of a vehicle's parameter row (``ROW``): its sensor model's per-step position noise
    (``sensors.sensors_of``; 0 with SIM_SENS_PRESET 0: the truth), seed, noise index and control rate."""
    index = int(row[ROW.noise_index])
    # (sensors off: not even sensors_of, whose first call from Python compiles it)
    on = int(row[ROW.SIM_SENS_PRESET]) != sensors.SENS_NONE
    sigma = float(sensors.sensors_of(row, index).pos_sigma) if on else 0.0
    return {"gnss_sigma_m": sigma, "sens_seed": float(row[ROW.SIM_SENS_SEED]), "noise_index": float(index),
            "ctl_rate_hz": float(row[ROW.CTL_RATE_HZ])}


def gnss_position_ned(rows, values: Mapping[str, object]) -> np.ndarray:
    """Where the GNSS receiver puts each row's vehicle: the sensor model's external position measurement
    at the row's control step (``sensors.external``: the truth + the white noise draw of that step, the
    very draw the estimator is given) when ``values`` gives a noise (``GNSS_VALUES``, per row or one for
    all; the sensors on), else the truth."""
    p = _col(rows, "pos_ned_m").copy()
    if _n(rows) == 0 or not all(k in values for k in GNSS_VALUES):
        return p
    each = {k: np.broadcast_to(np.asarray(values[k], dtype=float), (_n(rows),)) for k in GNSS_VALUES}
    steps = np.rint(rows[:, OUT.time_s] * each["ctl_rate_hz"]).astype(np.int64)
    for i in np.flatnonzero(each["gnss_sigma_m"] > 0.0):
        draws = noise.normals(int(each["sens_seed"][i]), int(each["noise_index"][i]),
                              int(steps[i]) * sensors.DRAWS_PER_STEP + _GNSS_DRAW, 3)
        p[i] += each["gnss_sigma_m"][i] * draws
    return p


def gps_raw_int_fields(rows, time_usec, home: Home, values: Mapping[str, object]) -> dict[str, np.ndarray]:
    """GPS_RAW_INT as PX4 sends its SITL receiver's sample (GPS_RAW_INT.hpp, SensorGpsSim.cpp): a 3-D fix,
    the position of ``gnss_position_ned`` in degE7 and mm above MSL (the ellipsoid's the same, as PX4
    SITL), the ground speed (cm/s) and the course over ground (cdeg, 0..35999, atan2(v_e, v_n)) of the
    true velocity (the sensor model measures no velocity), PX4 SITL's eph, epv, accuracies and satellites."""
    lat, lon, alt = ned_to_geodetic(gnss_position_ned(rows, values), home)
    v = _col(rows, "vel_ned_m_s")
    cog_deg = np.degrees(np.mod(np.arctan2(v[:, 1], v[:, 0]), 2.0 * math.pi))
    alt_mm = np.rint(alt * 1e3).astype(np.int64)
    n = _n(rows)
    return {"time_usec": np.broadcast_to(time_usec, (n,)), "fix_type": _full(rows, GPS_FIX_TYPE),
            "lat": np.rint(lat * 1e7).astype(np.int64), "lon": np.rint(lon * 1e7).astype(np.int64), "alt": alt_mm,
            "eph": _full(rows, GPS_EPH), "epv": _full(rows, GPS_EPV),
            "vel": fixed(np.hypot(v[:, 0], v[:, 1]), 100.0, 0, 0xFFFE),
            "cog": np.rint(cog_deg * 100.0).astype(np.int64) % 36000,
            "satellites_visible": _full(rows, GPS_SATELLITES), "alt_ellipsoid": alt_mm,
            "h_acc": _full(rows, GPS_H_ACC_MM), "v_acc": _full(rows, GPS_V_ACC_MM),
            "vel_acc": _full(rows, GPS_VEL_ACC_MM_S), "hdg_acc": _full(rows, 0), "yaw": _full(rows, 0)}


def scaled_imu_fields(rows, time_boot_ms, gravity_m_s2: float = GRAVITY_M_S2) -> dict[str, np.ndarray]:
    """SCALED_IMU as PX4 sends vehicle_imu (SCALED_IMU.hpp): the accelerometer's specific force in mG
    (1 g = CONSTANTS_ONE_G), the ground's reaction in it (row_specific_force_frd), and the gyroscope's
    reading (``est_omega_frd_rad_s``: the sensor model's, the truth with the sensors off) in mrad/s, body
    FRD; no magnetometer (0) and no temperature (0: unknown)."""
    f = fixed(row_specific_force_frd(rows, gravity_m_s2), 1e3 / ONE_G_M_S2, INT16_MIN, INT16_MAX)
    w = fixed(_col(rows, "est_omega_frd_rad_s"), 1e3, INT16_MIN, INT16_MAX)
    zero = _full(rows, 0)
    return {"time_boot_ms": np.broadcast_to(time_boot_ms, (_n(rows),)),
            "xacc": f[:, 0], "yacc": f[:, 1], "zacc": f[:, 2], "xgyro": w[:, 0], "ygyro": w[:, 1], "zgyro": w[:, 2],
            "xmag": zero, "ymag": zero, "zmag": zero, "temperature": zero}


def thrust_share(motor_rad_s, motor_max_rad_s: float) -> np.ndarray:
    """The rotors' thrust as a share of all they can give, sum k_f n_k^2 / (4 k_f n_max^2), 0..1: this
    vehicle's normalised thrust (its rotors tilt, so no single axis carries it)."""
    n = np.asarray(motor_rad_s, dtype=float)
    return np.sum(n * n, axis=-1) / (n.shape[-1] * motor_max_rad_s ** 2)


def vfr_hud_fields(rows, home: Home, armed, motor_max_rad_s: float) -> dict[str, np.ndarray]:
    """VFR_HUD as PX4 builds it from the estimate (VFR_HUD.hpp, vehicle_local_position): no airspeed
    sensor (NaN), ground speed |v_NE| and climb -v_D (m/s), heading in whole degrees 0..359, altitude above
    MSL (m); throttle 100 x the thrust share (%) while armed, else 0."""
    p, v = _col(rows, "est_pos_ned_m"), _col(rows, "est_vel_ned_m_s")
    heading = np.rint(np.degrees(np.mod(heading_rad(_col(rows, "est_quat")), 2.0 * math.pi))).astype(np.int64) % 360
    throttle = np.where(np.asarray(armed, dtype=bool),
                        np.floor(100.0 * thrust_share(_col(rows, "motor_rad_s"), motor_max_rad_s)), 0.0)
    return {"airspeed": _full(rows, np.nan), "groundspeed": np.hypot(v[:, 0], v[:, 1]), "heading": heading,
            "throttle": np.broadcast_to(throttle, (_n(rows),)).astype(np.int64),
            "alt": np.asarray(home.alt_m, dtype=float) - p[:, 2], "climb": -v[:, 2]}


def odometry_fields(rows, time_usec) -> dict[str, np.ndarray]:
    """ODOMETRY as PX4 sends its estimator's (ODOMETRY.hpp, vehicle_odometry): frame LOCAL_NED, child frame
    BODY_FRD, the estimated position and attitude, the estimated velocity turned into the body (R(q)^T v),
    the gyroscope's rates; covariances unknown (NaN first, as MAVLink says), estimator AUTOPILOT."""
    q = _col(rows, "est_quat")
    v_frd = world_to_body(q, _col(rows, "est_vel_ned_m_s"))
    p, w = _col(rows, "est_pos_ned_m"), _col(rows, "est_omega_frd_rad_s")
    cov = np.zeros((_n(rows), array_length(mavlink.MAVLink_odometry_message, "pose_covariance")))
    cov[:, 0] = np.nan
    return {"time_usec": np.broadcast_to(time_usec, (_n(rows),)),
            "frame_id": _full(rows, mavlink.MAV_FRAME_LOCAL_NED), "child_frame_id": _full(rows, mavlink.MAV_FRAME_BODY_FRD),
            "x": p[:, 0], "y": p[:, 1], "z": p[:, 2], "q": q, "vx": v_frd[:, 0], "vy": v_frd[:, 1], "vz": v_frd[:, 2],
            "rollspeed": w[:, 0], "pitchspeed": w[:, 1], "yawspeed": w[:, 2],
            "pose_covariance": cov, "velocity_covariance": cov, "reset_counter": _full(rows, 0),
            "estimator_type": _full(rows, mavlink.MAV_ESTIMATOR_TYPE_AUTOPILOT), "quality": _full(rows, 0)}


def altitude_fields(rows, time_usec, home: Home) -> dict[str, np.ndarray]:
    """ALTITUDE as PX4 builds it from the estimate (ALTITUDE.hpp): AMSL -z + the home's altitude, local
    and relative -z (home is the local origin); monotonic (PX4: the barometer's) the estimate's AMSL too,
    as there is no barometer model; no distance sensor: terrain and bottom clearance NaN (m)."""
    up = -_col(rows, "est_pos_ned_m")[:, 2]
    amsl = np.asarray(home.alt_m, dtype=float) + up
    nan = _full(rows, np.nan)
    return {"time_usec": np.broadcast_to(time_usec, (_n(rows),)), "altitude_monotonic": amsl,
            "altitude_amsl": amsl, "altitude_local": up, "altitude_relative": up,
            "altitude_terrain": nan, "bottom_clearance": nan}


def home_position_fields(n: int, home: Home, time_usec) -> dict[str, np.ndarray]:
    """The home point at the local origin, level, no approach vector; ``home`` one, or of arrays (n,)."""
    zero = np.zeros(n)
    fixed = lambda v, scale: np.broadcast_to(np.rint(np.asarray(v, dtype=float) * scale).astype(np.int64), (n,))  # noqa: E731
    return {"latitude": fixed(home.lat_deg, 1e7), "longitude": fixed(home.lon_deg, 1e7),
            "altitude": fixed(home.alt_m, 1e3), "x": zero, "y": zero, "z": zero,
            "q": np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)), "approach_x": zero, "approach_y": zero, "approach_z": zero,
            "time_usec": np.broadcast_to(time_usec, (n,))}


# --- the streams: one table for the headless log (tlog) and the SITL --------------------------------

@dataclass(frozen=True)
class StreamContext:
    """What a stream needs besides the OUT rows: the home point, the airframe's top motor speed (None:
    SERVO_OUTPUT_RAW cannot be built), g of the specific force, and the vehicle state the HEARTBEAT
    shows (armed, PX4 custom_mode, MAV_STATE)."""

    home: Home
    motor_max_rad_s: float | None
    gravity_m_s2: float
    armed: bool
    custom_mode: int
    system_status: int
    values: Mapping[str, object] = field(default_factory=dict)   # what other streams' fields read, by name


@dataclass(frozen=True)
class StreamSpec:
    """One telemetry stream: its message class, its fields of (rows, time_boot_ms, time_usec, context),
    and how many messages one row makes (DEBUG_VECT: one per DEBUG_VECTS entry, next to each other)."""

    cls: type
    fields: Callable[[np.ndarray, np.ndarray, np.ndarray, StreamContext], dict[str, np.ndarray]]
    per_row: int = 1
    needs_motor_max: bool = False
    needs_vehicle_state: bool = False   # the HEARTBEAT: armed, mode and state, not in the OUT row

    def available(self, ctx: StreamContext) -> bool:
        return not self.needs_motor_max or ctx.motor_max_rad_s is not None


# In the order a vehicle sends the streams due at one instant.
STREAMS: dict[str, StreamSpec] = {
    "HEARTBEAT": StreamSpec(mavlink.MAVLink_heartbeat_message, lambda r, ms, us, c: heartbeat_fields(
        _n(r), c.armed, c.custom_mode, c.system_status), needs_vehicle_state=True),
    "HOME_POSITION": StreamSpec(mavlink.MAVLink_home_position_message,
                                lambda r, ms, us, c: home_position_fields(_n(r), c.home, us)),
    "LOCAL_POSITION_NED": StreamSpec(mavlink.MAVLink_local_position_ned_message,
                                     lambda r, ms, us, c: local_position_ned_fields(r, ms)),
    "GLOBAL_POSITION_INT": StreamSpec(mavlink.MAVLink_global_position_int_message,
                                      lambda r, ms, us, c: global_position_int_fields(r, ms, c.home)),
    "ATTITUDE": StreamSpec(mavlink.MAVLink_attitude_message, lambda r, ms, us, c: attitude_fields(r, ms)),
    "ATTITUDE_QUATERNION": StreamSpec(mavlink.MAVLink_attitude_quaternion_message,
                                      lambda r, ms, us, c: attitude_quaternion_fields(r, ms)),
    "POSITION_TARGET_LOCAL_NED": StreamSpec(mavlink.MAVLink_position_target_local_ned_message,
                                            lambda r, ms, us, c: position_target_local_ned_fields(r, ms)),
    "ATTITUDE_TARGET": StreamSpec(mavlink.MAVLink_attitude_target_message,
                                  lambda r, ms, us, c: attitude_target_fields(r, ms)),
    "HIGHRES_IMU": StreamSpec(mavlink.MAVLink_highres_imu_message,
                              lambda r, ms, us, c: highres_imu_fields(r, us, c.gravity_m_s2)),
    "ACTUATOR_OUTPUT_STATUS": StreamSpec(mavlink.MAVLink_actuator_output_status_message,
                                         lambda r, ms, us, c: actuator_output_status_fields(r, us, c.values)),
    "SERVO_OUTPUT_RAW": StreamSpec(mavlink.MAVLink_servo_output_raw_message,
                                   lambda r, ms, us, c: servo_output_raw_fields(r, us, c.motor_max_rad_s,
                                                                                c.values),
                                   needs_motor_max=True),
    "DEBUG_VECT": StreamSpec(mavlink.MAVLink_debug_vect_message, lambda r, ms, us, c: debug_vects_fields(r, us),
                             per_row=len(DEBUG_VECTS)),
    "HIL_STATE_QUATERNION": StreamSpec(mavlink.MAVLink_hil_state_quaternion_message,
                                       lambda r, ms, us, c: hil_state_quaternion_fields(r, us, c.home)),
    "GPS_RAW_INT": StreamSpec(mavlink.MAVLink_gps_raw_int_message,
                              lambda r, ms, us, c: gps_raw_int_fields(r, us, c.home, c.values)),
    "SCALED_IMU": StreamSpec(mavlink.MAVLink_scaled_imu_message,
                             lambda r, ms, us, c: scaled_imu_fields(r, ms, c.gravity_m_s2)),
    "VFR_HUD": StreamSpec(mavlink.MAVLink_vfr_hud_message,
                          lambda r, ms, us, c: vfr_hud_fields(r, c.home, c.armed, c.motor_max_rad_s),
                          needs_motor_max=True),
    "ODOMETRY": StreamSpec(mavlink.MAVLink_odometry_message, lambda r, ms, us, c: odometry_fields(r, us)),
    "ALTITUDE": StreamSpec(mavlink.MAVLink_altitude_message, lambda r, ms, us, c: altitude_fields(r, us, c.home)),
}
# The streams PX4 SITL sends or answers on request that a headless log leaves out (rate 0 there): the network
# links stream some of them at PX4's rates (``streams.link_rates_hz``), the rest when a client asks
PX4_STREAMS = ("HIL_STATE_QUATERNION", "GPS_RAW_INT", "SCALED_IMU", "VFR_HUD", "ODOMETRY", "ALTITUDE")
STREAMED: tuple[str, ...] = tuple(STREAMS)
FAST_RATE_HZ = 50.0   # what plots and metrics read (docs/files.md: 50 Hz or more)
SLOW_RATE_HZ = 10.0   # views for ground stations that duplicate the fast streams (as PX4 streams them)
DEFAULT_RATE_HZ: dict[str, float] = {
    **{name: FAST_RATE_HZ for name in STREAMED},
    "HEARTBEAT": 1.0,
    "HOME_POSITION": 1.0,
    "GLOBAL_POSITION_INT": SLOW_RATE_HZ,
    "ATTITUDE": SLOW_RATE_HZ,
    "HIGHRES_IMU": SLOW_RATE_HZ,
    "SERVO_OUTPUT_RAW": SLOW_RATE_HZ,
    **{name: 0.0 for name in PX4_STREAMS},
}


def stream_messages(name: str, out, time_boot_ms: int, time_usec: int, ctx: StreamContext,
                    specs: Mapping[str, StreamSpec] = STREAMS) -> list:
    """The messages of stream ``name`` (one of ``specs``: STREAMED, or a table that adds streams reading
    ``ctx.values``) for ONE OUT row: what the SITL sends."""
    spec = specs[name]
    fields = spec.fields(_row(out), time_boot_ms, time_usec, ctx)
    return [message_from_fields(spec.cls, fields, i) for i in range(spec.per_row)]


# --- one row -> pymavlink message -------------------------------------------------------------------

def message_from_fields(cls, fields: dict[str, np.ndarray], i: int = 0):
    """The pymavlink message ``cls`` built from element i of every field array."""
    kwargs = {}
    for name in cls.fieldnames:
        value = np.asarray(fields[name])[i]
        kwargs[name] = value.tolist() if value.dtype.kind != "S" else bytes(value)
    return cls(**kwargs)


def _row(out) -> np.ndarray:
    row = np.asarray(out, dtype=float)
    if row.shape != (OUT.size,):
        raise ValueError(f"expected one OUT row of {OUT.size} values, got shape {row.shape}")
    return row[None, :]


def heartbeat(armed: bool, custom_mode: int, system_status: int) -> mavlink.MAVLink_heartbeat_message:
    """HEARTBEAT: quadrotor, PX4 autopilot, base_mode CUSTOM_MODE_ENABLED (| SAFETY_ARMED when armed)."""
    return message_from_fields(mavlink.MAVLink_heartbeat_message, heartbeat_fields(1, armed, custom_mode, system_status))


def local_position_ned(out, time_boot_ms: int) -> mavlink.MAVLink_local_position_ned_message:
    return message_from_fields(mavlink.MAVLink_local_position_ned_message,
                               local_position_ned_fields(_row(out), time_boot_ms))


def attitude(out, time_boot_ms: int) -> mavlink.MAVLink_attitude_message:
    """ZYX roll, pitch, yaw (rad) and body rates (rad/s)."""
    return message_from_fields(mavlink.MAVLink_attitude_message, attitude_fields(_row(out), time_boot_ms))


def attitude_quaternion(out, time_boot_ms: int) -> mavlink.MAVLink_attitude_quaternion_message:
    return message_from_fields(mavlink.MAVLink_attitude_quaternion_message,
                               attitude_quaternion_fields(_row(out), time_boot_ms))


def position_target_local_ned(out, time_boot_ms: int) -> mavlink.MAVLink_position_target_local_ned_message:
    """The position target and the velocity v_d the position loop asked for (eq. 15), LOCAL_NED;
    NaN components carry their ignore bit; acceleration, yaw and yaw rate are always ignored."""
    return message_from_fields(mavlink.MAVLink_position_target_local_ned_message,
                               position_target_local_ned_fields(_row(out), time_boot_ms))


def attitude_target(out, time_boot_ms: int) -> mavlink.MAVLink_attitude_target_message:
    """q = the attitude target q_d (ATTITUDE_IGNORE when NaN: rate mode), body rates = omega_d the
    attitude loop asked for (eq. 23); thrust 0 and ignored (the position loop owns the force)."""
    return message_from_fields(mavlink.MAVLink_attitude_target_message, attitude_target_fields(_row(out), time_boot_ms))


def actuator_output_status(out, time_usec: int) -> mavlink.MAVLink_actuator_output_status_message:
    """actuator[0..3] = motor speeds n_1..n_4 (rad/s), actuator[4..7] = tilt angles alpha_1..4 (rad)."""
    return message_from_fields(mavlink.MAVLink_actuator_output_status_message,
                               actuator_output_status_fields(_row(out), time_usec))


def servo_output_raw(out, time_usec: int, motor_max_rad_s: float) -> mavlink.MAVLink_servo_output_raw_message:
    """Channels 1-4 motors as PWM 1000 + 1000 n / n_max, channels 5-8 tilts as PWM 1500 + 500 alpha / pi
    (microseconds, rounded, clipped to [1000, 2000]); see servo_output_raw_fields."""
    return message_from_fields(mavlink.MAVLink_servo_output_raw_message,
                               servo_output_raw_fields(_row(out), time_usec, motor_max_rad_s))


def highres_imu(out, time_usec: int, gravity_m_s2: float = GRAVITY_M_S2) -> mavlink.MAVLink_highres_imu_message:
    """Accelerometer = specific force R(q)^T (a - [0, 0, g]) in FRD, gyro = omega (FRD)."""
    return message_from_fields(mavlink.MAVLink_highres_imu_message, highres_imu_fields(_row(out), time_usec, gravity_m_s2))


def debug_vects(out, time_usec: int) -> list[mavlink.MAVLink_debug_vect_message]:
    """One DEBUG_VECT per entry of DEBUG_VECTS (ESO_F, ESO_M, DIST_F, DIST_M, CMD_F, CMD_M, LOST_F, LOST_M,
    TDIST_F, TDIST_M)."""
    fields = debug_vects_fields(_row(out), time_usec)
    return [message_from_fields(mavlink.MAVLink_debug_vect_message, fields, i) for i in range(len(DEBUG_VECTS))]


def global_position_int(out, time_boot_ms: int, home: Home) -> mavlink.MAVLink_global_position_int_message:
    """Position from the flat-earth ned_to_geodetic about ``home``; heading from the yaw."""
    return message_from_fields(mavlink.MAVLink_global_position_int_message,
                               global_position_int_fields(_row(out), time_boot_ms, home))


def home_position(home: Home, time_usec: int) -> mavlink.MAVLink_home_position_message:
    return message_from_fields(mavlink.MAVLink_home_position_message, home_position_fields(1, home, time_usec))


def hil_state_quaternion(out, time_usec: int, home: Home) -> mavlink.MAVLink_hil_state_quaternion_message:
    """The true state (hil_state_quaternion_fields)."""
    return message_from_fields(mavlink.MAVLink_hil_state_quaternion_message,
                               hil_state_quaternion_fields(_row(out), time_usec, home))


def gps_raw_int(out, time_usec: int, home: Home, values: Mapping[str, object] | None = None
                ) -> mavlink.MAVLink_gps_raw_int_message:
    """The GNSS receiver's sample (gps_raw_int_fields; ``values``: gnss_values, None: the truth)."""
    return message_from_fields(mavlink.MAVLink_gps_raw_int_message,
                               gps_raw_int_fields(_row(out), time_usec, home, values or {}))


def scaled_imu(out, time_boot_ms: int, gravity_m_s2: float = GRAVITY_M_S2) -> mavlink.MAVLink_scaled_imu_message:
    """The IMU in mG and mrad/s (scaled_imu_fields)."""
    return message_from_fields(mavlink.MAVLink_scaled_imu_message, scaled_imu_fields(_row(out), time_boot_ms, gravity_m_s2))


def vfr_hud(out, home: Home, armed: bool, motor_max_rad_s: float) -> mavlink.MAVLink_vfr_hud_message:
    """The estimate as a HUD shows it (vfr_hud_fields)."""
    return message_from_fields(mavlink.MAVLink_vfr_hud_message, vfr_hud_fields(_row(out), home, armed, motor_max_rad_s))


def odometry(out, time_usec: int) -> mavlink.MAVLink_odometry_message:
    """The estimator's odometry, velocity in the body (odometry_fields)."""
    return message_from_fields(mavlink.MAVLink_odometry_message, odometry_fields(_row(out), time_usec))


def altitude(out, time_usec: int, home: Home) -> mavlink.MAVLink_altitude_message:
    """The estimate's altitudes (altitude_fields)."""
    return message_from_fields(mavlink.MAVLink_altitude_message, altitude_fields(_row(out), time_usec, home))
