"""The vehicle's sensors: an IMU (gyroscope, accelerometer) and an external position and attitude
measurement (motion capture or GNSS-like), with white noise, turn-on bias and a delay.

``SIM_SENS_PRESET`` picks a class of sensors (``PRESETS``); each value can be overridden by its own
parameter, whose default (-1, ``UNSET``) means "the preset's". Noise is given as a density (unit/sqrt(Hz),
as datasheets give it) and sampled once per control step of rate f_s as white noise of standard deviation
density * sqrt(f_s / 2): its one-sided power spectral density up to f_s / 2 is then density^2, whatever the
control rate. Draws come from ``tiltsitl.base.noise`` (a pure function of seed, vehicle and step).

A measurement of a slower device (20 Hz GNSS, 200 Hz cameras) is sampled at every control step here, with
the density of the real one (sigma sqrt(2 / f_device)): the same noise power in the estimator's pass band,
without modelling the sample-and-hold (docs/sensors.md).
"""

from __future__ import annotations

import collections
import math

import numpy as np

from tiltsitl.base import math3d as m3
from tiltsitl.base import noise
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)
from tiltsitl.base.params import ROW, UNSET, ParamError

SENS_NONE, SENS_MOCAP, SENS_GNSS = 0, 1, 2
# Injected failures of a sensor (the row's ``sens_fail`` columns, sitl/flight/failures.py), as PX4 SITL's simulated
# sensors have them (src/modules/simulation/failure_injection/failureInjection.cpp): off, no new sample; stuck, the
# last sample again and again. The IMU drives the loop, so an IMU that is off leaves its consumers with its last
# sample too (held_*); an external fix that is off gives none (NaN: the estimator runs on the IMU alone).
FAIL_NONE, FAIL_OFF, FAIL_STUCK = 0, 1, 2
FAIL_GYRO, FAIL_ACCEL, FAIL_POS, FAIL_ATT = 0, 1, 2, 3   # the columns of ``sens_fail``
NAN3, NAN4 = (math.nan, math.nan, math.nan), (math.nan, math.nan, math.nan, math.nan)

# The columns a preset fills, in this order (SI: rad, m, s, rad/s)
PRESET_FIELDS = ("SIM_GYR_ND", "SIM_GYR_BIAS", "SIM_ACC_ND", "SIM_ACC_BIAS", "SIM_POS_ND", "SIM_ATT_ND",
                 "SIM_POS_DELAY", "EST_POS_W", "EST_ATT_W")
_DEG = math.pi / 180.0
_G0 = 9.80665  # m/s^2 per g (the datasheet's unit)
# TDK InvenSense ICM-42688-P, datasheet DS-000347 revision 1.7: rate noise spectral density 2.8 mdps/sqrt(Hz),
# accelerometer noise spectral density 70 ug/sqrt(Hz); zero-rate output initial tolerance +-0.5 dps and
# zero-g initial tolerance +-20 mg (board level, before calibration), taken as the 1-sigma of the turn-on bias.
_IMU = (0.0028 * _DEG, 0.5 * _DEG, 70e-6 * _G0, 20e-3 * _G0)
PRESETS = (
    (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0),   # none: the controllers see the truth (nothing is read)
    # motion capture, Vicon / OptiTrack class: 0.2 mm and 0.05 deg RMS at 200 Hz, 4 ms from exposure to
    # the vehicle; the estimator trusts it at 30 rad/s in position and attitude
    _IMU + (0.2e-3 * math.sqrt(2.0 / 200.0), 0.05 * _DEG * math.sqrt(2.0 / 200.0), 0.004, 30.0, 30.0),
    # GNSS, u-blox ZED-F9P RTK class (datasheet UBX-17051259: 0.01 m + 1 ppm CEP, up to 20 Hz): 1 cm RMS at
    # 20 Hz, 110 ms delay (PX4's EKF2_GPS_DELAY default); attitude from an AHRS class device, 0.5 deg RMS at
    # 50 Hz; the estimator's crossovers 4 rad/s (position) and 2 rad/s (attitude)
    _IMU + (0.01 * math.sqrt(2.0 / 20.0), 0.5 * _DEG * math.sqrt(2.0 / 50.0), 0.110, 4.0, 2.0),
)
MAX_DELAY_STEPS = 1024     # rows of a vehicle's measurement delay buffer at most
EST_ZETA = 1.0 / math.sqrt(2.0)  # the position filter's damping ratio
DRAWS_PER_STEP = 12        # normals per step: gyro 3, accelerometer 3, position 3, attitude 3
# one row of the delay buffer: a step's external measurement, the IMU's increments over it, and the step
BUF = collections.namedtuple("BUF", ["z_pos", "z_quat", "gyro", "accel", "stamp", "size"])(0, 3, 7, 10, 13, 14)

Sensors = collections.namedtuple("Sensors", [
    "on", "key", "gyr_sigma", "acc_sigma", "gyr_bias", "acc_bias", "pos_sigma", "att_sigma",
    "delay", "k1", "k2", "k_att", "g",
    "fail",                                   # (gyro, accelerometer, position, attitude): FAIL_*
    "held_gyro", "held_accel", "held_pos", "held_quat",   # what a failed one keeps giving
])


@jit
def resolved(row, col, preset, field):
    """The value of parameter column ``col``: its own, or the preset's where it is unset (negative)."""
    v = row[col]
    return PRESETS[preset][field] if v < 0.0 else v


@jit
def delay_steps(row):
    """The measurement delay in whole control steps (rounded), 0 with the sensors off."""
    preset = int(row[ROW.SIM_SENS_PRESET])
    if preset == SENS_NONE:
        return 0
    return int(round(resolved(row, ROW.SIM_POS_DELAY, preset, 6) * row[ROW.CTL_RATE_HZ]))


@jit
def gains(row):
    """(k1, k2, k_att): the estimator's per-step correction gains (``control.estimator``)."""
    preset = int(row[ROW.SIM_SENS_PRESET])
    dt = 1.0 / row[ROW.CTL_RATE_HZ]
    w = resolved(row, ROW.EST_POS_W, preset, 7)
    return 2.0 * EST_ZETA * w * dt, w * w * dt, resolved(row, ROW.EST_ATT_W, preset, 8) * dt


@jit
def sensors_of(row, vehicle):
    """The vehicle's sensors from its parameter row: per-step standard deviations, the turn-on biases
    (fixed by seed and vehicle), the delay in steps and the estimator's gains."""
    preset = int(row[ROW.SIM_SENS_PRESET])
    key = noise.stream_key(int(row[ROW.SIM_SENS_SEED]), vehicle)
    root = math.sqrt(0.5 * row[ROW.CTL_RATE_HZ])  # density -> per-step sigma
    bias_key = noise.mix64(key ^ np.uint64(0xB1A5B1A5B1A5B1A5))  # the biases' own stream
    k1, k2, k_att = gains(row)
    return Sensors(preset != SENS_NONE, key,
                   resolved(row, ROW.SIM_GYR_ND, preset, 0) * root, resolved(row, ROW.SIM_ACC_ND, preset, 2) * root,
                   noise.normal3(bias_key, 0, resolved(row, ROW.SIM_GYR_BIAS, preset, 1)),
                   noise.normal3(bias_key, 3, resolved(row, ROW.SIM_ACC_BIAS, preset, 3)),
                   resolved(row, ROW.SIM_POS_ND, preset, 4) * root, resolved(row, ROW.SIM_ATT_ND, preset, 5) * root,
                   delay_steps(row), k1, k2, k_att, row[ROW.gravity_m_s2],
                   (int(row[ROW.sens_fail]), int(row[ROW.sens_fail + 1]), int(row[ROW.sens_fail + 2]),
                    int(row[ROW.sens_fail + 3])),
                   _row3(row, ROW.held_gyro_rad_s), _row3(row, ROW.held_accel_m_s2), _row3(row, ROW.held_pos_ned_m),
                   (row[ROW.held_quat], row[ROW.held_quat + 1], row[ROW.held_quat + 2], row[ROW.held_quat + 3]))


@jit
def _row3(row, i):
    return (row[i], row[i + 1], row[i + 2])


@jit
def gyro(sens, step, omega_frd_rad_s):
    """The gyroscope's reading of the body rate at control step ``step``: truth + turn-on bias + white noise
    (the same draws for every reading of that step); a failed gyroscope its held reading."""
    if sens.fail[FAIL_GYRO] != FAIL_NONE:
        return sens.held_gyro
    return m3.add(m3.add(omega_frd_rad_s, sens.gyr_bias), noise.normal3(sens.key, step * DRAWS_PER_STEP, sens.gyr_sigma))


@jit
def accelerometer(sens, step, specific_force_frd):
    """The accelerometer's reading of a specific force (m/s^2, body): truth + turn-on bias + white noise; a
    failed accelerometer its held reading."""
    if sens.fail[FAIL_ACCEL] != FAIL_NONE:
        return sens.held_accel
    return m3.add(m3.add(specific_force_frd, sens.acc_bias),
                  noise.normal3(sens.key, step * DRAWS_PER_STEP + 3, sens.acc_sigma))


@jit
def imu_increments(sens, step, before, after, dt):
    """(gyro, accelerometer) as an IMU that integrates over the control period from state ``before`` to
    ``after`` (p, v, q, w) delivers them (its delta-angle and delta-velocity over dt): the mean body rate
    log(q0^-1 q1) / dt, and the mean specific force R(q_mid)^T ((v1 - v0) / dt - g e_3) in the body at the
    period's mid attitude, each with the step's bias and noise. The ground's reaction is in it (held still,
    it reads minus gravity), and with zero noise the estimator's prediction is the motion itself."""
    _, v0, q0, _ = before
    _, v1, q1, _ = after
    dtheta = m3.qlog(m3.qmul(m3.qconj(q0), q1))
    q_mid = m3.qmul(q0, m3.qexp(m3.scale(0.5, dtheta)))
    a = m3.scale(1.0 / dt, m3.sub(v1, v0))
    f = m3.rotate_inv(q_mid, (a[0], a[1], a[2] - sens.g))
    return gyro(sens, step, m3.scale(1.0 / dt, dtheta)), accelerometer(sens, step, f)


@jit
def external(sens, step, pos_ned_m, quat):
    """(position, attitude) of the external measurement at control step ``step``: position + white noise;
    the attitude turned by a small random rotation vector of white noise (radians per axis, body frame). A part
    that is off gives NaN (no fix), one that is stuck its held value."""
    j = step * DRAWS_PER_STEP
    z_p = m3.add(pos_ned_m, noise.normal3(sens.key, j + 6, sens.pos_sigma))
    z_q = m3.qnormalize(m3.qmul(quat, m3.qexp(noise.normal3(sens.key, j + 9, sens.att_sigma))))
    fail_p, fail_q = sens.fail[FAIL_POS], sens.fail[FAIL_ATT]
    if fail_p != FAIL_NONE:
        z_p = NAN3 if fail_p == FAIL_OFF else sens.held_pos
    if fail_q != FAIL_NONE:
        z_q = NAN4 if fail_q == FAIL_OFF else sens.held_quat
    return z_p, z_q


def check(row: np.ndarray) -> None:
    """Refuse sensor settings the core cannot run, naming the parameter: a delay longer than the buffer,
    an estimator gain that makes its discrete correction overshoot (k1 or k_att of 1 or more)."""
    if int(row[ROW.SIM_SENS_PRESET]) == SENS_NONE:
        return
    d, rate = delay_steps(row), row[ROW.CTL_RATE_HZ]
    if d > MAX_DELAY_STEPS:
        raise ParamError(f"SIM_POS_DELAY: {d / rate:g} s is {d} control steps at CTL_RATE_HZ {rate:g}, more than "
                         f"the delay buffer's {MAX_DELAY_STEPS}")
    k1, _, k_att = gains(row)
    if k1 >= 1.0:
        raise ParamError(f"EST_POS_W: {k1 * rate / (2.0 * EST_ZETA):g} rad/s corrects {k1:.3g} of the error per "
                         f"control step at CTL_RATE_HZ {rate:g}; it must stay below 1")
    if k_att >= 1.0:
        raise ParamError(f"EST_ATT_W: {k_att * rate:g} rad/s corrects {k_att:.3g} of the error per control step "
                         f"at CTL_RATE_HZ {rate:g}; it must stay below 1")


assert UNSET < 0.0  # resolved() reads a negative column as "the preset's"
