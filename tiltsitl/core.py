"""The simulation core: N vehicles, each with its controller, allocation and physics, stepped at once.

One compiled function (``_advance``) advances one vehicle by a number of control periods, each
step a chain of small inlined stages: setpoint -> outer loops -> ESO-PD (or PID) inner loops ->
allocation with saturation -> observers -> output row -> actuators and RK4 rigid-body physics with
disturbances and the ground (the output row, the constrained solver and the sensor stages, off the hot
path, are compiled on their own and called). ``advance`` runs it
over every vehicle (in parallel threads for large batches), so a single vehicle, the SITL,
the headless runner and a 16384-vehicle sweep share the same arithmetic bit for bit. A call in which no
vehicle has its sensors on runs ``_advance`` compiled without them (``buf`` None: numba prunes the sensor
branches), the pre-sensor arithmetic alone; the first call with sensors compiles the other specialisation.

The core holds no sockets, clocks or files: arrays in, arrays out (layouts in ``layout.py``).
"""

from __future__ import annotations

import collections
import contextlib
import math
import os
import subprocess
import sys
import warnings
from dataclasses import dataclass

import numba as nb
import numpy as np

from tiltsitl.allocation import constrained
from tiltsitl.allocation.linear import rotor_command
from tiltsitl.base import math3d as m3
from tiltsitl.base import airframe as airframes
from tiltsitl.base.airframe import Airframe
from tiltsitl.base.layout import (
    ATT_MODE_ATTITUDE,
    CTRL,
    OUT,
    POS_MODE_POSITION,
    SETPOINT,
    STATE,
    hold_setpoint,   # noqa: F401 - the core's callers take it from here too
)
from tiltsitl.base.params import (AIRFRAME_COLUMNS, ALLOC_CONSTRAINED, BY_NAME, CTL_PARAM_SLOTS, DIST_PAPER, NO_HOLD,
                                  ROW, ParamError, defaults, validated)
from tiltsitl.control import cascade, eso_pd, estimator, pid
from tiltsitl.plant import sensors
from tiltsitl.plant.disturbance import disturbance_of, disturbance_rk4, profile, rk4_rotations
from tiltsitl.plant.sensors import BUF
from tiltsitl.plant.dynamics import (
    derivative,
    first_order,
    first_order_angle,
    rate_limited,
    ground_contact,
    rk4_step,
    rotor_geometry,
    rotor_wrench_at,
    rotor_wrench_trig,
)

# A stage of the step: a small compiled function that ends up inlined into ``_advance``, so the loop reads
# as the pipeline does at no cost per call. forceinline, not numba's inline="always": numba compiles each
# stage on its own, once per argument types (a small function, quick to type), and marks it alwaysinline for
# LLVM, which inlines it into ``_advance`` when it optimises the kernel's module: the same machine code,
# bit for bit the same arithmetic, and as fast or faster (README, Speed). inline="always" instead copied
# and typed every stage and every helper below it into one function of tens of thousands of IR lines: type
# inference, SSA and the inlining itself on that one function were nine tenths of a fresh install's first
# run (53 of 57 s; the whole first run now takes about 21 s of CPU). NumPy's error model as the kernel's
# (below): a stage compiled on its own would otherwise take the error model of its first caller.
stage = nb.njit(cache=True, nogil=True, forceinline=True, error_model="numpy")
# The one helper numba still inlines in its own IR: it is called with literal indices (0..7), and numba
# compiles a separate function for each literal argument of a call it does not inline.
tiny = nb.njit(cache=True, nogil=True, inline="always")
# The compiled functions the stages are inlined into. NumPy's error model: a float division by zero gives
# inf or NaN instead of raising ZeroDivisionError, so numba tests no divisor (about forty a step, bit for
# bit the same quotients). The divisors are validated parameters (rate, mass, inertia, k_f), a thrust
# tested > 0 first, or a quaternion's norm; a state gone to NaN shows as NaN in the row, not as a crash.
kernel = nb.njit(cache=True, nogil=True, error_model="numpy")

ZERO3 = (0.0, 0.0, 0.0)
_OUT_WIDTH = OUT.size   # an int for compiled code (a layout's .size is a Python-side attribute)
ZERO4, ONE4 = (0.0, 0.0, 0.0, 0.0), (1.0, 1.0, 1.0, 1.0)
_AIRFRAME_WIDTH = sum(width for _, width in AIRFRAME_COLUMNS)   # the row's first columns: the airframe's
_MEM_WIDTH = CTRL["ctl_mem"].stop - CTRL["ctl_mem"].start       # a user controller's memory
_SP_WIDTH = SETPOINT.size

# What ``_advance`` reads from a parameter row once per call, named (numba builds these in compiled code).
# The step then passes tuples, never arrays: an array handed to a function costs a reference-count
# update (an atomic add on the array's header) on entry and on exit, and the setpoint table, the
# pseudo-inverses and the output arrays are shared by every thread of a batch.
Model = collections.namedtuple("Model", [
    "dt", "mult", "h",            # control period, RK4 steps per period, RK4 step (s)
    "m_nom", "J_nom", "g",        # the controller's mass (kg), diagonal inertia (kg m^2), gravity (m/s^2)
    "m_true", "J_true",           # the simulated body's (SIM_MASS_SCALE, SIM_J_SCALE)
    "failed",                     # failed motor 1..4, 0 none
    "tc_m", "tc_s", "ideal",      # motor and servo time constants (s); ideal: both follow at once
    "srv_rate",                   # tilt servo slew-rate limit (rad/s), 0 none
    "continuous_tilt",            # the tilt limits cover the circle: the servo turns the shorter way round
    "lazy_tilt",                  # ideal actuators, tilt limits that cannot clip: atan2 only when a tilt is shown
    "geometry",                   # (arm, k_f, c_d) for the rotor wrench
    "limits",                     # (k_f, n_min, n_max, tilt_min, tilt_max) for the allocation
    "dist",                       # the disturbance profile's parameters
    "armed", "td",                # armed flag; the disturbance clock's zero (s)
    "holding",                    # an injected failure holds a motor or a tilt whatever its command
    "hold_n", "hold_t",           # the held motor speeds (rad/s) and tilts (rad), NaN where the actuator follows
])
# One setpoint row, read into scalars once per step (indexing ``sp`` in place: an array view per step
# would cost a reference-count update on the shared setpoint table, from every thread).
Setpoint = collections.namedtuple("Setpoint", ["pos_mode", "att_mode", "pos_ned_m", "vel_ned_m_s", "acc_ned_m_s2",
                                               "quat", "omega_frd_rad_s", "omega_dot_rad_s2"])
UNUSED_N = ((0.0, 1.0), (0.0, 1.0), (0.0, 1.0), (0.0, 1.0))   # (N_l, N_v) of tilts that are no NaN
NO_ROTATIONS = ((1.0, 0.0), (1.0, 0.0), (1.0, 0.0), (1.0, 0.0))  # rk4_rotations where no profile reads them


@stage
def _tup3(a, i):
    return (a[i], a[i + 1], a[i + 2])


@stage
def _tup4(a, i):
    return (a[i], a[i + 1], a[i + 2], a[i + 3])


@stage
def _put(a, i, v):
    for j in range(len(v)):
        a[i + j] = v[j]


@tiny
def _tup6(a, i, j):
    return (a[i, j, 0], a[i, j, 1], a[i, j, 2], a[i, j, 3], a[i, j, 4], a[i, j, 5])


@stage
def _pinv_rows(pinv, failed):
    """A^+ of the airframe (with the failed motor's columns removed) as eight 6-tuples."""
    return (_tup6(pinv, failed, 0), _tup6(pinv, failed, 1), _tup6(pinv, failed, 2), _tup6(pinv, failed, 3),
            _tup6(pinv, failed, 4), _tup6(pinv, failed, 5), _tup6(pinv, failed, 6), _tup6(pinv, failed, 7))


@stage
def _lag4(actual, command, h, tau):
    return (first_order(actual[0], command[0], h, tau), first_order(actual[1], command[1], h, tau),
            first_order(actual[2], command[2], h, tau), first_order(actual[3], command[3], h, tau))


@stage
def _lag4_angle(actual, command, h, tau):
    return (first_order_angle(actual[0], command[0], h, tau), first_order_angle(actual[1], command[1], h, tau),
            first_order_angle(actual[2], command[2], h, tau), first_order_angle(actual[3], command[3], h, tau))


@stage
def _rate_limit4(before, after, max_step, wrap):
    return (rate_limited(before[0], after[0], max_step, wrap), rate_limited(before[1], after[1], max_step, wrap),
            rate_limited(before[2], after[2], max_step, wrap), rate_limited(before[3], after[3], max_step, wrap))


@stage
def _lag_actuators(model, act, n_cmd, tilt_cmd, h):
    """The actuators (motor speeds, tilts) after h seconds of first-order lag towards the commands, the
    tilts then held to the servo's slew rate (SIM_SRV_RATE). Ideal actuators are the commands (as each lag
    with a zero time constant returns them), with no test per actuator."""
    if model.ideal:
        return n_cmd, tilt_cmd
    n_act, tilt_act = act
    if model.continuous_tilt:
        tilt = _lag4_angle(tilt_act, tilt_cmd, h, model.tc_s)
    else:  # end stops: the servo cannot pass through them, whichever way is shorter
        tilt = _lag4(tilt_act, tilt_cmd, h, model.tc_s)
    if model.srv_rate > 0.0:
        tilt = _rate_limit4(tilt_act, tilt, model.srv_rate * h, model.continuous_tilt)
    return _lag4(n_act, n_cmd, h, model.tc_m), tilt


@stage
def _held(cmd, hold):
    """What an actuator does: its command, or the value a failure holds it at (not NaN)."""
    return (cmd[0] if math.isnan(hold[0]) else hold[0], cmd[1] if math.isnan(hold[1]) else hold[1],
            cmd[2] if math.isnan(hold[2]) else hold[2], cmd[3] if math.isnan(hold[3]) else hold[3])


@stage
def _any_held(hold):
    return not (math.isnan(hold[0]) and math.isnan(hold[1]) and math.isnan(hold[2]) and math.isnan(hold[3]))


@stage
def _model(row):
    dt = 1.0 / row[ROW.CTL_RATE_HZ]
    mult = int(row[ROW.SIM_PHYS_MULT])
    m_nom = row[ROW.mass_kg]
    J_nom = _tup3(row, ROW.inertia_kg_m2)
    js = row[ROW.SIM_J_SCALE]
    tc_m, tc_s, srv_rate = row[ROW.SIM_MOT_TC], row[ROW.SIM_SRV_TC], row[ROW.SIM_SRV_RATE]
    ideal = tc_m <= 0.0 and tc_s <= 0.0 and srv_rate <= 0.0
    continuous = row[ROW.tilt_min_rad] <= -math.pi and row[ROW.tilt_max_rad] >= math.pi
    hold_n, hold_t = _tup4(row, ROW.motor_hold_rad_s), _tup4(row, ROW.tilt_hold_rad)
    holding = _any_held(hold_n) or _any_held(hold_t)
    # the motor the allocation does without: SIM_MOT_FAIL, else the one an injected failure removed
    failed = int(row[ROW.SIM_MOT_FAIL])
    if failed == 0:
        failed = int(row[ROW.motor_removed])
    return Model(dt, mult, dt / mult, m_nom, J_nom, row[ROW.gravity_m_s2], m_nom * row[ROW.SIM_MASS_SCALE],
                 (J_nom[0] * js, J_nom[1] * js, J_nom[2] * js), failed,
                 tc_m, tc_s, ideal, srv_rate, continuous, ideal and continuous and not holding, rotor_geometry(row),
                 (row[ROW.kf_n_s2], row[ROW.motor_min_rad_s], row[ROW.motor_max_rad_s], row[ROW.tilt_min_rad],
                  row[ROW.tilt_max_rad]), profile(row), row[ROW.armed] != 0.0, row[ROW.dist_t0_s],
                 holding, hold_n, hold_t)


@stage
def _setpoint(sp, t, sp_t0, sp_dt):
    """The setpoint row in force at t: row j = (t - sp_t0) / sp_dt, held after the last (a table of one
    row, as a hold or a swarm's vehicle has: that row, with no division a step)."""
    if sp.shape[0] == 1:
        j = 0
    else:
        j = int((t - sp_t0) / sp_dt + 1e-6)
        j = 0 if j < 0 else (sp.shape[0] - 1 if j >= sp.shape[0] else j)
    return Setpoint(int(sp[j, SETPOINT.pos_mode]), int(sp[j, SETPOINT.att_mode]),
                    (sp[j, SETPOINT.pos_ned_m], sp[j, SETPOINT.pos_ned_m + 1], sp[j, SETPOINT.pos_ned_m + 2]),
                    (sp[j, SETPOINT.vel_ned_m_s], sp[j, SETPOINT.vel_ned_m_s + 1], sp[j, SETPOINT.vel_ned_m_s + 2]),
                    (sp[j, SETPOINT.acc_ned_m_s2], sp[j, SETPOINT.acc_ned_m_s2 + 1], sp[j, SETPOINT.acc_ned_m_s2 + 2]),
                    (sp[j, SETPOINT.quat], sp[j, SETPOINT.quat + 1], sp[j, SETPOINT.quat + 2], sp[j, SETPOINT.quat + 3]),
                    (sp[j, SETPOINT.omega_frd_rad_s], sp[j, SETPOINT.omega_frd_rad_s + 1],
                     sp[j, SETPOINT.omega_frd_rad_s + 2]),
                    (sp[j, SETPOINT.omega_dot_rad_s2], sp[j, SETPOINT.omega_dot_rad_s2 + 1],
                     sp[j, SETPOINT.omega_dot_rad_s2 + 2]))


@stage
def _controller(gains, model, s, body, mem, armed):
    """The built-in controller the row names (CTL_TYPE), through the contract (docs/controllers.md):
    (F_d world NED N, M_d body FRD N m, its memory, the loops' targets the telemetry row shows). Their
    shared cascade once, then the compensation of the one the row names (``wrench`` of either, split: with
    the whole cascade in each branch the step ran 5 % slower)."""
    terms = cascade.loops(gains, s, body)
    if gains.pid:
        return pid.compensated(gains, model, mem, armed, terms)
    return eso_pd.compensated(gains, model, mem, armed, terms)


@stage
def _user_wrench(fn, t, s, body, dt, airframe, prm, mem, state, ref, w, armed, fault):
    """A user controller's wanted wrench (control/user.py: the contract's array form) and whether it faulted:
    a NaN or inf in it stops the vehicle's motors for good (the caller reports it). Disarmed, or faulted, it is
    not called: zero wrench, its memory zero (as the built-in observers and integrators start anew)."""
    if not armed or fault:
        for i in range(mem.shape[0]):
            mem[i] = 0.0
        return ZERO3, ZERO3, fault
    _put(state, 0, body[0])
    _put(state, 3, body[1])
    _put(state, 6, body[2])
    _put(state, 10, body[3])
    _put(ref, SETPOINT.pos_ned_m, s.pos_ned_m)
    _put(ref, SETPOINT.vel_ned_m_s, s.vel_ned_m_s)
    _put(ref, SETPOINT.acc_ned_m_s2, s.acc_ned_m_s2)
    _put(ref, SETPOINT.quat, s.quat)
    _put(ref, SETPOINT.omega_frd_rad_s, s.omega_frd_rad_s)
    _put(ref, SETPOINT.omega_dot_rad_s2, s.omega_dot_rad_s2)
    ref[SETPOINT.pos_mode] = s.pos_mode
    ref[SETPOINT.att_mode] = s.att_mode
    fn(t, state, ref, dt, airframe, prm, mem, w)
    for i in range(6):
        if not math.isfinite(w[i]):
            return ZERO3, ZERO3, True
    return (w[0], w[1], w[2]), (w[3], w[4], w[5]), False


@stage
def _user_observe(fn, t, body, dt, airframe, prm, mem, state, applied, F_app, M_app):
    """A user controller's observe call with the wrench the rotors were commanded to make (its state array
    still holds this step's state)."""
    _put(applied, 0, F_app)
    _put(applied, 3, M_app)
    fn(t, state, dt, airframe, prm, mem, applied)


@stage
def _allocation(model, pinv, q, F_d, M_d, armed):
    """Allocate the wrench (eqs. 35-37); returns (F_d body, saturated, the wrench the commands make:
    F body, M body, F world, and the commands: motor speeds, tilts). With ``model.lazy_tilt`` a tilt
    is NaN where it is atan2(N_l, N_v), and the last item holds (N_l, N_v) of the four rotors."""
    F_d_frd = m3.rotate_inv(q, F_d)
    wrench = F_d_frd + M_d
    lim, failed = model.limits, model.failed
    angle = not model.lazy_tilt
    r0 = rotor_command(pinv[0], pinv[1], wrench, lim, failed == 1, angle)
    r1 = rotor_command(pinv[2], pinv[3], wrench, lim, failed == 2, angle)
    r2 = rotor_command(pinv[4], pinv[5], wrench, lim, failed == 3, angle)
    r3 = rotor_command(pinv[6], pinv[7], wrench, lim, failed == 4, angle)
    if armed:
        n_cmd, tilt_cmd = (r0[0], r1[0], r2[0], r3[0]), (r0[1], r1[1], r2[1], r3[1])
        sin_cmd, cos_cmd = (r0[2], r1[2], r2[2], r3[2]), (r0[3], r1[3], r2[3], r3[3])
        saturated = r0[4] or r1[4] or r2[4] or r3[4]
    else:
        n_cmd, tilt_cmd, sin_cmd, cos_cmd, saturated = ZERO4, ZERO4, ZERO4, ONE4, False
    F_app_frd, M_app = rotor_wrench_trig(model.geometry, n_cmd, sin_cmd, cos_cmd)
    return F_d_frd, saturated, F_app_frd, M_app, m3.rotate(q, F_app_frd), n_cmd, tilt_cmd, (r0[5], r1[5], r2[5], r3[5])


@stage
def _allocation_constrained(model, gains, table, q, F_d, M_d, armed, wrench, n_buf, tilt_buf):
    """``_allocation`` with the rotor limits as constraints and the moment served before the force
    (``allocation.constrained``: a small cone program per step, on the work arrays ``wrench``, ``n_buf``,
    ``tilt_buf``); the same returns, every tilt an angle (none left NaN)."""
    F_d_frd = m3.rotate_inv(q, F_d)
    _put(wrench, 0, F_d_frd)
    _put(wrench, 3, M_d)
    kf, n_min, n_max, tilt_min, tilt_max = model.limits
    saturated = constrained.allocate(table, wrench, kf, n_min, n_max, tilt_min, tilt_max, model.failed,
                                     gains.w_f, gains.w_m, n_buf, tilt_buf)
    if armed:
        n_cmd, tilt_cmd = _tup4(n_buf, 0), _tup4(tilt_buf, 0)
    else:
        n_cmd, tilt_cmd, saturated = ZERO4, ZERO4, False
    sin_cmd = (math.sin(tilt_cmd[0]), math.sin(tilt_cmd[1]), math.sin(tilt_cmd[2]), math.sin(tilt_cmd[3]))
    cos_cmd = (math.cos(tilt_cmd[0]), math.cos(tilt_cmd[1]), math.cos(tilt_cmd[2]), math.cos(tilt_cmd[3]))
    F_app_frd, M_app = rotor_wrench_trig(model.geometry, n_cmd, sin_cmd, cos_cmd)
    return F_d_frd, saturated, F_app_frd, M_app, m3.rotate(q, F_app_frd), n_cmd, tilt_cmd, UNUSED_N


@stage
def _tilt(tilt, N):
    """A lazily allocated tilt: atan2(N_l, N_v) where ``_allocation`` left it NaN."""
    return math.atan2(N[0], N[1]) if math.isnan(tilt) else tilt


@stage
def _tilts(tilt, N):
    return (_tilt(tilt[0], N[0]), _tilt(tilt[1], N[1]), _tilt(tilt[2], N[2]), _tilt(tilt[3], N[3]))


# Compiled on its own, not inlined: it runs once a call (or a logged step), so the call costs nothing
# that shows, and the kernels with and without sensors share one compiled copy (a shorter cold compile).
@kernel
def _output_row(out, model, t, s, body, ref, cmd, ctl, act, seen):
    """The telemetry row of this control step: the state it starts from, what was asked and applied,
    and the state the controllers saw (``seen``: the estimate, or the truth without sensors)."""
    p, v, q, w = body
    F_d, M_d, F_d_frd, saturated, F_app_frd, M_app, F_app = cmd
    zf2, zm2 = ctl[1], ctl[3]
    m_true, m_nom, J_nom, g = model.m_true, model.m_nom, model.J_nom, model.g
    n_act, tilt_act = act
    dF, dM = disturbance_of(model.dist, _disturbance_time(model, t))
    out[OUT.time_s] = t
    _put(out, OUT.pos_ned_m, p)
    _put(out, OUT.vel_ned_m_s, v)
    _put(out, OUT.quat, q)
    _put(out, OUT.omega_frd_rad_s, w)
    _put(out, OUT.motor_rad_s, n_act)
    _put(out, OUT.tilt_rad, tilt_act)
    if s.pos_mode == POS_MODE_POSITION:
        _put(out, OUT.sp_pos_ned_m, s.pos_ned_m)
    else:
        _put(out, OUT.sp_pos_ned_m, (math.nan, math.nan, math.nan))
    _put(out, OUT.sp_vel_ned_m_s, ref[0])
    if s.att_mode == ATT_MODE_ATTITUDE:
        _put(out, OUT.sp_quat, s.quat)
    else:
        _put(out, OUT.sp_quat, (math.nan, math.nan, math.nan, math.nan))
    _put(out, OUT.sp_omega_frd_rad_s, ref[2])
    _put(out, OUT.cmd_force_ned_n, F_d)
    _put(out, OUT.cmd_moment_frd_nm, M_d)
    _put(out, OUT.lost_force_frd_n, m3.sub(F_d_frd, F_app_frd))
    _put(out, OUT.lost_moment_frd_nm, m3.sub(M_d, M_app))
    _put(out, OUT.eso_force_ned_n, m3.scale(m_nom, zf2))
    _put(out, OUT.eso_moment_frd_nm, (J_nom[0] * zm2[0], J_nom[1] * zm2[1], J_nom[2] * zm2[2]))
    _put(out, OUT.dist_force_ned_n, dF)
    _put(out, OUT.dist_moment_frd_nm, dM)
    out[OUT.saturated] = 1.0 if saturated else 0.0
    out[OUT.on_ground] = 1.0 if ground_contact(p, v, w)[3] else 0.0  # the state this row shows
    # the body's rates of change (eqs. 5, 8) under the wrench the rotors really make (lagging actuators:
    # not the applied command; ideal ones: the applied wrench, bit for bit what the command makes): the
    # true acceleration, and the true total disturbance, less what the nominal model explains with the
    # applied command (the ESOs' known part, eqs. 19, 27)
    F_b, M_b = (F_app_frd, M_app) if model.ideal and not model.holding else rotor_wrench_at(model.geometry, n_act,
                                                                                              tilt_act)
    _, v_dot, _, w_dot = derivative(v, q, w, F_b, M_b, dF, dM, m_true, model.J_true, g)
    _put(out, OUT.acc_ned_m_s2, v_dot)
    _put(out, OUT.total_dist_force_ned_n, (m_nom * v_dot[0] - F_app[0], m_nom * v_dot[1] - F_app[1],
                                           m_nom * v_dot[2] - F_app[2] - m_nom * g))
    _put(out, OUT.total_dist_moment_frd_nm, (J_nom[0] * w_dot[0] - M_app[0], J_nom[1] * w_dot[1] - M_app[1],
                                             J_nom[2] * w_dot[2] - M_app[2]))
    _put(out, OUT.est_pos_ned_m, seen[0])
    _put(out, OUT.est_vel_ned_m_s, seen[1])
    _put(out, OUT.est_quat, seen[2])
    _put(out, OUT.est_omega_frd_rad_s, seen[3])


@stage
def _buf3(buf, r, j):
    return (buf[r, j], buf[r, j + 1], buf[r, j + 2])


@stage
def _buf4(buf, r, j):
    return (buf[r, j], buf[r, j + 1], buf[r, j + 2], buf[r, j + 3])


@stage
def _put_buf(buf, r, j, v):
    for i in range(len(v)):
        buf[r, j + i] = v[i]


@stage
def _predicted(model, est, buf, r):
    """``est`` carried one control period on by the IMU increments kept in row ``r`` of the buffer."""
    return estimator.predict(est[0], est[1], est[2], _buf3(buf, r, BUF.gyro), _buf3(buf, r, BUF.accel),
                             model.g, model.dt)


@stage
def _corrected(sens, est, z_p, z_q):
    """``est`` corrected by the measurement; a measurement that is off (NaN, plant/sensors.py) corrects nothing."""
    innov_p, innov_r = estimator.innovations(z_p, z_q, est[0], est[2])
    if math.isnan(z_p[0]):
        innov_p = ZERO3
    if math.isnan(z_q[0]):
        innov_r = ZERO3
    return estimator.correct(est[0], est[1], est[2], innov_p, innov_r, sens.k1, sens.k2, sens.k_att)


# The sensor stages are compiled on their own, not inlined: only the kernel with sensors calls them (once
# a step), and inlining them there would compile the whole step a second time over for that kernel.
@kernel
def _sense(sens, model, step, body, est, est_step, buf):
    """Read the sensors at control step ``step`` and estimate the state the controllers see.

    ``est`` is the estimator's prediction for step ``est_step``, before that step's measurement. Without
    delay est_step is this step: the measurement corrects it at once. With a delay of d steps the estimator
    runs d steps behind, on the delayed horizon: the measurement of step - d (row ``step % d`` of the ring
    buffer, with the IMU increments of that step) corrects the prediction for step - d, and the IMU
    increments of steps step - d .. step - 1 are replayed from there to now (d predictions per step: the
    delay is compensated exactly, not fed back). Until the first delayed measurement arrives (the first d
    steps) the prediction is replayed uncorrected. Returns (p, v, q, the gyroscope's rate: what the controllers
    see; the estimator's prediction and its step after this step's IMU increments are known)."""
    p, v, q, w = body
    z_p, z_q = sensors.external(sens, step, p, q)
    rate = sensors.gyro(sens, step, w)
    d = sens.delay
    if d == 0:
        x = _corrected(sens, est, z_p, z_q)
        return (x[0], x[1], x[2], rate), x, step
    first = step - d
    r = step % d
    if est_step == first and buf[r, BUF.stamp] == first:
        base = _corrected(sens, est, _buf3(buf, r, BUF.z_pos), _buf4(buf, r, BUF.z_quat))
        est = _predicted(model, base, buf, r)
        est_step = first + 1
        x = est
    else:
        if est_step < first or est_step > step:  # stale (the buffer was made anew): start over from here
            est_step = step
        x = est
    for j in range(est_step, step):   # replay the IMU to now
        x = _predicted(model, x, buf, j % d)
    _put_buf(buf, r, BUF.z_pos, z_p)  # row r now holds this step (its IMU increments follow the plant)
    _put_buf(buf, r, BUF.z_quat, z_q)
    buf[r, BUF.stamp] = step
    return (x[0], x[1], x[2], rate), est, est_step


@kernel
def _imu_step(sens, model, step, before, after, est, est_step, buf):
    """The IMU's increments over control step ``step`` (state ``before`` -> ``after``) carry the estimate to
    the next step or, with a delay, wait in row ``step % delay`` of the buffer for the replays of the next
    delay steps. Returns the estimate and its step."""
    gyro, accel = sensors.imu_increments(sens, step, before, after, model.dt)
    if sens.delay == 0:
        return estimator.predict(est[0], est[1], est[2], gyro, accel, model.g, model.dt), step + 1
    r = step % sens.delay
    _put_buf(buf, r, BUF.gyro, gyro)
    _put_buf(buf, r, BUF.accel, accel)
    return est, est_step


@stage
def _disturbance_time(model, t):
    """t on the disturbance clock. From zero (a headless run): t itself. After a reset moved its zero
    (RESET_POSE_COMMAND, ``dist_t0_s``): the whole control steps since then times dt, the very times k dt at
    which a headless run evaluates it, so that a flown run after a reset meets its headless twin's
    disturbance bit for bit (t - t0 would differ in the last bits: t is counted from boot)."""
    if model.td == 0.0:
        return t
    return math.floor((t - model.td) / model.dt + 0.5) * model.dt


@stage
def _actuators_and_plant(model, t, body, act, n_cmd, tilt_cmd, F_app_frd, M_app, rot):
    """Hold the commands over ``mult`` RK4 steps: actuator lags, rotor wrench, disturbance, rigid body,
    ground. Returns the body state (p, v, q, w) and the actuators (motor speeds, tilts) at t + dt."""
    p, v, q, w = body
    n_act, tilt_act = act
    h = model.h
    t_dist = _disturbance_time(model, t)   # the step's start on the disturbance clock (the same for every sub-step)
    for sub in range(model.mult):
        ts = t_dist + sub * h
        n_act, tilt_act = _lag_actuators(model, (n_act, tilt_act), n_cmd, tilt_cmd, h)
        if model.ideal:  # n_act, tilt_act == n_cmd, tilt_cmd: the wrench is the commands' (held ones included)
            F_b, M_b = F_app_frd, M_app
        else:
            F_b, M_b = rotor_wrench_at(model.geometry, n_act, tilt_act)
        d0, d_half, d1 = disturbance_rk4(model.dist, ts, h, rot)
        p, v, q, w = rk4_step(p, v, q, w, F_b, M_b, d0, d_half, d1, model.m_true, model.J_true, model.g, h)
        p, v, w, _ = ground_contact(p, v, w)
    return (p, v, q, w), (n_act, tilt_act)


@kernel
def _advance(x, c, row, pinv, sp, sp_t0, sp_dt, t0, n_steps, log_every, out, log, vehicle, buf, work, user):
    """Advance one vehicle (state x, controller c, parameter row) by ``n_steps`` control periods from
    time t0. Setpoint row j = (t - sp_t0) / sp_dt of ``sp`` (held after the last). Writes the output row
    of the last step into ``out`` and, when log_every > 0, every log_every-th step into ``log``.
    ``vehicle`` (its index) keys its sensor noise; ``buf`` is its measurement delay buffer (rows BUF), or
    None when no vehicle of the call has sensors: numba then prunes every sensor branch (``sensing``)
    before it compiles, so that kernel is the sensor-free arithmetic alone, and the kernel with sensors
    is a second specialisation of this one source, compiled only when a vehicle needs it. ``work`` (the
    constrained allocation's work arrays: wrench 6, speeds 4, tilts 4) is None in the same way when no vehicle
    of the call allocates with constraints (CTL_ALLOC): that kernel has no cone solver to compile. ``user``
    is None (the built-in controllers, inlined) or a user controller's two compiled functions (control/user.py),
    called through their function type: one kernel serves every user controller, compiled once.

    Each step: (sensors -> estimator) -> setpoint -> controller (its wanted wrench) -> allocation -> the
    controller's observe (the wrench applied) -> output row -> actuators and plant. Without sensors
    (SIM_SENS_PRESET 0) the controllers see the truth."""
    sensing = buf is not None  # a compile-time constant: buf's type is None or an array
    constraining = work is not None  # the same for the constrained allocation
    builtin = user is None  # the same for a user controller
    model, gains = _model(row), cascade.gains(row)
    if not builtin:
        u_wrench, u_observe = user
        u_airframe, u_prm = row[0:_AIRFRAME_WIDTH], row[ROW.ctl_param:ROW.ctl_param + CTL_PARAM_SLOTS]
        u_mem = c[CTRL.ctl_mem:CTRL.ctl_mem + _MEM_WIDTH]
        u_state, u_ref, u_w, u_applied = np.empty(13), np.empty(_SP_WIDTH), np.empty(6), np.empty(6)
        fault = c[CTRL.ctl_fault] != 0.0
    if sensing:
        sens = sensors.sensors_of(row, vehicle)
        est = (_tup3(c, CTRL.est_pos_ned_m), _tup3(c, CTRL.est_vel_ned_m_s), _tup4(c, CTRL.est_quat))
        est_step = int(c[CTRL.est_step])
    rate = row[ROW.CTL_RATE_HZ]
    pinv_k = _pinv_rows(pinv, model.failed)
    armed = model.armed
    body = (_tup3(x, STATE.pos_ned_m), _tup3(x, STATE.vel_ned_m_s), _tup4(x, STATE.quat),
            _tup3(x, STATE.omega_frd_rad_s))
    ctl = (_tup3(c, CTRL.eso_f_z1), _tup3(c, CTRL.eso_f_z2), _tup3(c, CTRL.eso_m_z1), _tup3(c, CTRL.eso_m_z2),
           _tup3(c, CTRL.pid_int_v), _tup3(c, CTRL.pid_int_w))
    act = (_tup4(x, STATE.motor_rad_s), _tup4(x, STATE.tilt_rad))
    N_act = ((0.0, 1.0), (0.0, 1.0), (0.0, 1.0), (0.0, 1.0))
    # the paper profile's RK4 rotations (six sines and cosines a call: a swarm's one-step calls feel them)
    rot = rk4_rotations(model.h) if model.dist[0] == DIST_PAPER else NO_ROTATIONS
    table = pinv[model.failed]   # A^+ over A^T for the constrained allocation (read only when it is on)
    if constraining:
        wrench, n_buf, tilt_buf = work[0:6], work[6:10], work[10:14]
    for k in range(n_steps):
        t = t0 + k * model.dt
        if sensing and sens.on:
            step = int(round(t * rate))  # the noise's counter: the same step whatever the calls' lengths
            seen, est, est_step = _sense(sens, model, step, body, est, est_step, buf)
        else:
            seen = body
        s = _setpoint(sp, t, sp_t0, sp_dt)
        ctl_before = ctl
        if builtin:
            F_d, M_d, ctl, ref = _controller(gains, model, s, seen, ctl, armed)
            on = armed
        else:
            F_d, M_d, now = _user_wrench(u_wrench, t, s, seen, model.dt, u_airframe, u_prm, u_mem, u_state, u_ref,
                                         u_w, armed, fault)
            if now and not fault:
                c[CTRL.ctl_fault_s] = t   # the time the controller first gave a NaN or inf (what is reported)
            fault = now
            ref = (s.vel_ned_m_s, s.acc_ned_m_s2, s.omega_frd_rad_s, s.omega_dot_rad_s2)
            on = armed and not fault   # a faulted controller's vehicle: motors stopped
        F_d_frd, saturated, F_app_frd, M_app, F_app, n_cmd, tilt_cmd, N_cmd = _allocation(
            model, pinv_k, seen[2], F_d, M_d, on)
        # where the pseudo-inverse's answer fits the limits it is the constrained optimum: CTL_ALLOC = 1 then
        # flies the paper's allocation bit for bit, and solves the cone program only on a saturated step
        if constraining and gains.constrained and saturated:
            F_d_frd, saturated, F_app_frd, M_app, F_app, n_cmd, tilt_cmd, N_cmd = _allocation_constrained(
                model, gains, table, seen[2], F_d, M_d, on, wrench, n_buf, tilt_buf)
            if builtin and gains.pid:
                ctl = pid.integrators_without_windup(model, ctl, ctl_before, seen, ref, F_d, M_d, F_app, M_app)
        if builtin:
            ctl = eso_pd.observe(gains, model, ctl, seen, F_app, M_app, armed)   # the PID's too (pid.py)
        elif on:
            _user_observe(u_observe, t, seen, model.dt, u_airframe, u_prm, u_mem, u_state, u_applied, F_app, M_app)
        if model.holding:   # an injected failure: the held actuators make another wrench than the one applied
            n_cmd, tilt_cmd = _held(n_cmd, model.hold_n), _held(tilt_cmd, model.hold_t)
            F_plant, M_plant = rotor_wrench_at(model.geometry, n_cmd, tilt_cmd)
        else:
            F_plant, M_plant = F_app_frd, M_app
        write_log = log_every > 0 and k % log_every == 0
        if write_log or k == n_steps - 1:
            # the row shows the actuators as held over this step's first RK4 step: those that make its wrench
            held = _lag_actuators(model, act, n_cmd, tilt_cmd, model.h)
            held = (held[0], _tilts(held[1], N_cmd))
            _output_row(out, model, t, s, body, ref, (F_d, M_d, F_d_frd, saturated, F_app_frd, M_app, F_app), ctl, held,
                        seen)
            if write_log:
                r = k // log_every
                if r < log.shape[0]:
                    for i in range(out.shape[0]):
                        log[r, i] = out[i]
        before = body
        body, act = _actuators_and_plant(model, t, body, act, n_cmd, tilt_cmd, F_plant, M_plant, rot)
        if sensing and sens.on:  # the IMU's increments over this period carry the estimate to the next step
            est, est_step = _imu_step(sens, model, step, before, body, est, est_step, buf)
        N_act = N_cmd  # what the tilts now held were allocated from

    if model.lazy_tilt and n_steps > 0:  # the last row shows these very tilts: their atan2 once, not twice
        act = (act[0], _tup4(out, OUT.tilt_rad))
    else:
        act = (act[0], _tilts(act[1], N_act))

    _put(x, STATE.motor_rad_s, act[0])
    _put(x, STATE.tilt_rad, act[1])
    p, v, q, w = body
    _put(x, STATE.pos_ned_m, p)
    _put(x, STATE.vel_ned_m_s, v)
    _put(x, STATE.quat, q)
    _put(x, STATE.omega_frd_rad_s, w)
    zf1, zf2, zm1, zm2, iv, iw = ctl
    _put(c, CTRL.eso_f_z1, zf1)
    _put(c, CTRL.eso_f_z2, zf2)
    _put(c, CTRL.eso_m_z1, zm1)
    _put(c, CTRL.eso_m_z2, zm2)
    _put(c, CTRL.pid_int_v, iv)
    _put(c, CTRL.pid_int_w, iw)
    if not (sensing and sens.on):  # the estimator, when turned on, starts from the state
        est, est_step = (p, v, q), int(round((t0 + n_steps * model.dt) * rate))
    c[CTRL.est_step] = est_step
    if not builtin:
        c[CTRL.ctl_fault] = 1.0 if fault else 0.0
    _put(c, CTRL.est_pos_ned_m, est[0])
    _put(c, CTRL.est_vel_ned_m_s, est[1])
    _put(c, CTRL.est_quat, est[2])


@nb.njit(cache=True, nogil=True)
def _advance_serial(x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log, buf, work, user):
    for i in range(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log, buf, work, user)


@nb.njit(cache=True, nogil=True, parallel=True)
def _advance_parallel(x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log, buf, work, user):
    for i in nb.prange(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log, buf, work, user)


@nb.njit(cache=True, nogil=True)
def _advance_each_serial(x, c, row, pinv, sp, t0, duration, out, buf, work, user):
    log = np.empty((x.shape[0], 0, _OUT_WIDTH))  # no log: one empty allocation a call, a view per vehicle
    for i in range(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp[i:i + 1], t0, 1.0, t0, duration, 0.0, out, log, buf, work, user)


@nb.njit(cache=True, nogil=True, parallel=True)
def _advance_each_parallel(x, c, row, pinv, sp, t0, duration, out, buf, work, user):
    log = np.empty((x.shape[0], 0, _OUT_WIDTH))
    for i in nb.prange(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp[i:i + 1], t0, 1.0, t0, duration, 0.0, out, log, buf, work, user)


@nb.njit(cache=True, nogil=True)
def _advance_one(i, x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log, buf, work, user):
    """Vehicle i of a call: ``log`` has a (possibly empty) page per vehicle, ``out`` a row per vehicle or
    none (keep_out=False: a scratch row), ``buf`` a delay buffer per vehicle or None (sensors compiled out),
    ``work`` a row of work arrays per vehicle or None (the constrained allocation compiled out)."""
    rate = row[i, ROW.CTL_RATE_HZ]
    n_steps = int(round(duration * rate))
    log_every = int(round(rate / log_hz)) if log_hz > 0.0 else 0
    o = out[i] if out.shape[0] > 0 else np.empty(out.shape[1])
    lg = log[i]
    b = None if buf is None else buf[i]  # pruned at compile time, as in _advance
    w = None if work is None else work[i]
    _advance(x[i], c[i], row[i], pinv, sp, sp_t0, sp_dt, t0, n_steps, log_every, o, lg, int(row[i, ROW.noise_index]), b,
             w, user)


@nb.njit(cache=True, nogil=True)
def _scan_rows(row):
    """(highest control rate Hz, delay buffer rows, any vehicle with its sensors on, any vehicle with the
    constrained allocation) of a fleet's parameter rows: what a call needs to know of them, in one pass (the
    rows may change between calls)."""
    rate, rows, sensing, constraining = 0.0, 0, False, False
    for i in range(row.shape[0]):
        rate = max(rate, row[i, ROW.CTL_RATE_HZ])
        if int(row[i, ROW.SIM_SENS_PRESET]) != sensors.SENS_NONE:
            sensing = True
            rows = max(rows, sensors.delay_steps(row[i]))
        if int(row[i, ROW.CTL_ALLOC]) == ALLOC_CONSTRAINED:
            constraining = True
    return rate, rows, sensing, constraining


# ----------------------------------------------------------------------------------------------
# The Python side: building parameter rows and initial states, and a small object around them.

PARALLEL_MIN_VEHICLES = 8  # below this the thread pool's start-up costs more than it saves
# advance_each steps a swarm a few control periods at a time: the thread pool pays off only above this
# many vehicle-steps per call (below, its hand-over costs more, and far more on a busy machine)
PARALLEL_MIN_VEHICLE_STEPS = 20000


def parameter_row(airframe: Airframe, params: dict[str, float] | None = None, controller=None) -> np.ndarray:
    """The core's parameter row for one vehicle: the airframe, then every parameter (user units
    converted by their scale), then the armed flag (1), then the user ``controller``'s parameters (its
    defaults under the given ones). Unknown names, bad values and another user controller's parameters
    raise ParamError."""
    given = validated(params or {})
    values = defaults()
    values["SIM_MOT_TC"] = airframe.motor_time_constant_s
    values["SIM_SRV_TC"] = airframe.servo_time_constant_s
    values.update(given)
    row = np.empty(ROW.size)
    for name, _ in AIRFRAME_COLUMNS:  # named as the Airframe's fields
        row[ROW[name]] = getattr(airframe, name)

    for name, value in values.items():
        prm = BY_NAME[name]
        if prm.in_row and prm.slot < 0:
            row[ROW[name]] = value * prm.scale
    row[ROW["ctl_param"]] = 0.0
    if controller is not None:   # (without one, a user controller's parameters are not the core's: ignored)
        own = {p.name for p in controller.params}
        for name in given:
            if BY_NAME[name].slot >= 0 and name not in own:
                raise ParamError(f"{name} is a parameter of another user controller than {controller.name}")
        for p in controller.params:
            row[ROW.ctl_param + p.slot] = values[p.name] * p.scale
    row[ROW.armed] = 1.0
    row[ROW.dist_t0_s] = 0.0
    row[ROW.noise_index] = 0.0
    clear_failures(row)
    sensors.check(row)
    return row


def clear_failures(row: np.ndarray) -> None:
    """No injected failure in a parameter row: every actuator follows its command, every sensor reads."""
    row[ROW.motor_removed] = 0.0
    row[ROW["motor_hold_rad_s"]] = NO_HOLD
    row[ROW["tilt_hold_rad"]] = NO_HOLD
    row[ROW["sens_fail"]] = sensors.FAIL_NONE
    for name in ("held_gyro_rad_s", "held_accel_m_s2", "held_pos_ned_m", "held_quat"):
        row[ROW[name]] = 0.0


def initial_state(pos_ned_m=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0), vel_ned_m_s=(0.0, 0.0, 0.0),
                  omega_frd_rad_s=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """(x, c) for a vehicle at rest (motors stopped) with its observers matching the state."""
    x = np.zeros(STATE.size)
    x[STATE["pos_ned_m"]] = pos_ned_m
    x[STATE["vel_ned_m_s"]] = vel_ned_m_s
    q = np.asarray(quat, dtype=float)
    x[STATE["quat"]] = q / np.linalg.norm(q)
    x[STATE["omega_frd_rad_s"]] = omega_frd_rad_s
    c = np.zeros(CTRL.size)
    c[CTRL["eso_f_z1"]] = vel_ned_m_s
    c[CTRL["eso_m_z1"]] = omega_frd_rad_s
    c[CTRL["est_pos_ned_m"]] = x[STATE["pos_ned_m"]]
    c[CTRL["est_vel_ned_m_s"]] = x[STATE["vel_ned_m_s"]]
    c[CTRL["est_quat"]] = x[STATE["quat"]]
    return x, c


@dataclass
class Fleet:
    """N vehicles of one airframe: state ``x`` (N, STATE), controllers ``c`` (N, CTRL), parameter rows
    ``row`` (N, ROW.size), and the time ``t`` (s) they have reached. ``advance`` moves them all."""

    airframe: Airframe
    x: np.ndarray
    c: np.ndarray
    row: np.ndarray
    t: float = 0.0

    controller: object = None   # a user controller (control/user.py), None: the built-in one CTL_TYPE names

    def __post_init__(self):
        self.pinv = constrained.allocation_tables(self.airframe)  # A^+ over A^T, per failed motor
        self.out = np.zeros((self.x.shape[0], OUT.size))
        self.buf = np.empty((self.x.shape[0], 0, BUF.size))
        self.work = None   # the constrained allocation's work arrays, made when a vehicle needs them

    def delay_buffer(self) -> np.ndarray | None:
        """The vehicles' measurement delay buffers (N, rows, BUF.size), or None when no vehicle has its
        sensors on (the kernel compiled without sensors runs)."""
        _, rows, sensing, _ = _scan_rows(self.row)
        return self._delay_buffer(rows, sensing)

    def _delay_buffer(self, rows: int, sensing: bool) -> np.ndarray | None:
        """``delay_buffer`` from ``_scan_rows``: as many rows as the longest delay needs (none without
        delay, so a large batch pays nothing); made anew, empty, when that changes."""
        if not sensing:
            return None
        if self.buf.shape[1] != rows:
            self.buf = np.zeros((self.n, rows, BUF.size))
            self.buf[:, :, BUF.stamp] = -1.0  # no measurement yet
        return self.buf

    def _work(self, constraining: bool) -> np.ndarray | None:
        """The constrained allocation's work arrays, or None when no vehicle allocates with constraints (the
        kernel compiled without that allocator runs: a fresh install's first run does not compile it)."""
        if not constraining:
            return None
        if self.work is None:
            self.work = np.empty((self.n, 14))   # wrench 6, motor speeds 4, tilts 4 (``_advance``)
        return self.work

    def _user(self):
        """The kernel's ``user`` argument: the user controller's compiled functions, or None."""
        return None if self.controller is None else self.controller.functions

    def faulted(self) -> np.ndarray:
        """(N,) bool: the vehicles whose user controller gave a NaN or inf wrench (motors stopped since)."""
        return self.c[:, CTRL.ctl_fault] != 0.0

    def stepper(self, setpoints: np.ndarray, sp_dt: float):
        """A function that advances every vehicle by one control period a call, its arguments made once (the
        setpoint table from time 0, as ``advance`` with sp_t0 = 0): the Python path's loop
        (``runner.simulate_python``) calls it at the control rate, where ``advance``'s checks would cost
        more than the step."""
        sp = np.ascontiguousarray(np.atleast_2d(setpoints), dtype=float)
        _, rows, sensing, constraining = _scan_rows(self.row)
        buf, work, user, row = self._delay_buffer(rows, sensing), self._work(constraining), self._user(), self.row
        log, dt = np.empty((self.n, 0, _OUT_WIDTH)), 1.0 / float(self.row[0, ROW.CTL_RATE_HZ])
        args = (self.x, self.c, row, self.pinv, sp, 0.0, sp_dt, 0.0, dt, 0.0, self.out, log, buf, work, user)
        with _quiet(self.controller):   # compiled (or loaded) now, not in the loop
            _advance_serial(self.x[:0], self.c[:0], row[:0], self.pinv, sp, 0.0, sp_dt, self.t, dt, 0.0, self.out[:0],
                            log[:0], None if buf is None else buf[:0], None if work is None else work[:0], user)
            # the compiled function itself: the dispatcher would type the arguments again each call, and a user
            # controller's function types take it 55 us (the compiled call 12 us; the step itself under 1 us)
            compiled = _advance_serial.overloads.get(tuple(nb.typeof(a) for a in args))
        fn = _advance_serial if compiled is None else compiled.entry_point

        def step() -> None:
            fn(self.x, self.c, row, self.pinv, sp, 0.0, sp_dt, self.t, dt, 0.0, self.out, log, buf, work, user)
            self.t += dt
        return step

    @classmethod
    def create(cls, airframe: Airframe, params: list[dict[str, float]] | dict[str, float] | None = None,
               n: int | None = None, pos_ned_m=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0),
               controller=None) -> "Fleet":
        """``params``: one dict for every vehicle (with ``n``), or one dict per vehicle. ``controller``: a user
        controller (control/user.py) flying every vehicle, None for the built-in one."""
        plist = params if isinstance(params, list) else [params or {}] * (n or 1)
        rows = np.stack([parameter_row(airframe, p, controller) for p in plist])
        rows[:, ROW.noise_index] = np.arange(len(plist))
        x0, c0 = initial_state(pos_ned_m, quat)
        return cls(airframe, np.tile(x0, (len(plist), 1)), np.tile(c0, (len(plist), 1)), rows, controller=controller)

    @property
    def n(self) -> int:
        return self.x.shape[0]

    def advance(self, duration_s: float, setpoints: np.ndarray, sp_t0: float | None = None,
                sp_dt: float = 1.0, log_hz: float = 0.0, keep_out: bool = True) -> np.ndarray | None:
        """Advance every vehicle by ``duration_s`` (each at its own control rate). ``setpoints`` is
        (S, SETPOINT.size): row j applies from sp_t0 + j sp_dt (sp_t0 defaults to the current time).
        Returns the log (N, rows, OUT.size) sampled at log_hz, or None when log_hz is 0."""
        sp = np.ascontiguousarray(np.atleast_2d(setpoints), dtype=float)
        if sp.shape[1] != SETPOINT.size:
            raise ValueError(f"setpoints need {SETPOINT.size} columns, got {sp.shape[1]}")
        if log_hz > 0:
            rows = int(math.floor(duration_s * log_hz + 1e-9)) + (0 if _ends_on_sample(duration_s, log_hz) else 1)
            log = np.full((self.n, rows, OUT.size), np.nan)
        else:
            log = np.empty((self.n, 0, _OUT_WIDTH))
        out = self.out if keep_out else np.empty((0, log.shape[2]))
        _, rows, sensing, constraining = _scan_rows(self.row)
        fn = _advance_parallel if self.n >= PARALLEL_MIN_VEHICLES else _advance_serial
        with _quiet(self.controller):
            fn(self.x, self.c, self.row, self.pinv, sp, float(self.t if sp_t0 is None else sp_t0), float(sp_dt),
               float(self.t), float(duration_s), float(log_hz), out, log, self._delay_buffer(rows, sensing),
               self._work(constraining), self._user())
        self.t += duration_s
        return log if log_hz > 0 else None

    def advance_each(self, duration_s: float, setpoints: np.ndarray) -> None:
        """Advance every vehicle by ``duration_s``, vehicle i holding its own setpoint row
        ``setpoints[i]`` ((N, SETPOINT.size): N independent vehicles, as a swarm flies them)."""
        sp = np.ascontiguousarray(setpoints, dtype=float)
        if sp.shape != (self.n, SETPOINT.size):
            raise ValueError(f"setpoints need shape ({self.n}, {SETPOINT.size}), got {sp.shape}")
        rate, rows, sensing, constraining = _scan_rows(self.row)
        work = self.n * duration_s * rate
        fn = _advance_each_parallel if work >= PARALLEL_MIN_VEHICLE_STEPS else _advance_each_serial
        with _quiet(self.controller):
            fn(self.x, self.c, self.row, self.pinv, sp, float(self.t), float(duration_s), self.out,
               self._delay_buffer(rows, sensing), self._work(constraining), self._user())
        self.t += duration_s


@contextlib.contextmanager
def _quiet(controller):
    """Around a kernel call with a user controller: numba calls its first-class function types experimental
    and says so at each compile; the kernel's use of them is tested (tests/control/test_user.py), so the
    warning would only alarm the user. Without one, the warnings' state is not touched."""
    if controller is None:
        yield
        return
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", nb.NumbaExperimentalFeatureWarning)
        yield


def _ends_on_sample(duration_s: float, log_hz: float) -> bool:
    """A run of duration T logs samples at 0, 1/f, ... strictly before T (the state at T is the next call's)."""
    return abs(duration_s * log_hz - round(duration_s * log_hz)) < 1e-9


# ----------------------------------------------------------------------------------------------
# Compiling ahead. Each variant of the kernel compiles (or loads from numba's on-disk cache) on the first
# call that needs it: ``_advance`` with or without the sensors, with or without the constrained allocation,
# and the entry points around it (one vehicle, a batch on the thread pool, a swarm's advance_each). The
# first of a fresh install compiles every stage (about 15 s); another variant reuses them (a few seconds).

# The parameters that select each variant, written out (CTL_ALLOC's default is 1, the constrained allocation;
# the paper's pseudo-inverse alone is CTL_ALLOC 0, as mission/gain_k.toml flies it).
VARIANTS = {"plain": {"CTL_ALLOC": 0}, "sensors": {"SIM_SENS_PRESET": 1, "CTL_ALLOC": 1},
            "constrained": {"CTL_ALLOC": 1}}


def warm(params: dict | None = None, parallel: bool = True) -> None:
    """Compile (or load) every entry point a fleet of ``params`` calls: advance and advance_each on one
    vehicle and, with ``parallel``, on the thread pool (a batch of PARALLEL_MIN_VEHICLES, and enough
    vehicle-steps for advance_each to take it)."""
    airframe, hold = airframes.load(), hold_setpoint()
    fleet = Fleet.create(airframe, params, n=1)
    fleet.advance(0.001, hold)
    fleet.advance_each(0.001, hold[np.newaxis])
    if parallel:
        big = Fleet.create(airframe, params, n=PARALLEL_MIN_VEHICLES)
        big.advance(0.001, hold)
        steps = PARALLEL_MIN_VEHICLE_STEPS / big.n / float(big.row[0, ROW.CTL_RATE_HZ])
        big.advance_each(steps, np.tile(hold, (big.n, 1)))


def kernel_variant(row: np.ndarray) -> tuple[bool, bool]:
    """The variant of the compiled core a fleet of parameter rows (N, ROW.size) needs: (with sensors, with the
    constrained allocation)."""
    _, _, sensing, constraining = _scan_rows(row)
    return bool(sensing), bool(constraining)


def cached_variants(entries=None) -> set[tuple[bool, bool]] | None:
    """The variants (``kernel_variant``) that numba's on-disk cache holds for this install for every one of
    ``entries`` (the compiled entry points; default the one-vehicle kernel, ``advance`` on one vehicle); None
    when the cache cannot be read (numba's internals moved)."""
    held = None
    try:
        for entry in entries or (_advance_serial,):
            index = entry._cache._cache_file._load_index()
            # a key is (argument types, codegen): the delay buffers and the work arrays (before the user
            # controller) are None for the kernel compiled without sensors or without the constrained
            # allocation; the built-in controllers' kernel has None for the user controller
            found = {(str(key[0][-3]) != "none", str(key[0][-2]) != "none") for key in index
                     if str(key[0][-1]) == "none"}
            held = found if held is None else held & found
    except Exception:   # noqa: BLE001 - a private numba API: without it nothing is known, nothing is said
        return None
    return held


# what ``warm`` compiles: every entry point a fleet of one variant may call (a swarm's advance_each among them)
WARM_ENTRIES = (_advance_serial, _advance_parallel, _advance_each_serial, _advance_each_parallel)


def variant_params(variant: tuple[bool, bool]) -> dict[str, int]:
    """Parameters that select ``variant`` (with sensors, with the constrained allocation), for ``warm``."""
    sensing, constraining = variant
    return {"SIM_SENS_PRESET": 1 if sensing else 0, "CTL_ALLOC": ALLOC_CONSTRAINED if constraining else 0}


def uncached_variants() -> list[str]:
    """The names of the VARIANTS numba's on-disk cache does not hold yet for every entry point ``warm``
    compiles (none when it cannot tell)."""
    cached = cached_variants(WARM_ENTRIES)
    if cached is None:
        return []
    airframe = airframes.load()
    return [name for name, params in VARIANTS.items()
            if kernel_variant(parameter_row(airframe, params)[np.newaxis]) not in cached]


def compile_in_background(variants=("sensors", "plain"), nice: int = 10) -> subprocess.Popen:
    """Start a process that ``warm``s the named VARIANTS (or parameter dicts) into numba's cache, ``nice``d (by
    default a low priority: it takes an idle core's time, not this process's), and return it. A call here that needs one of them
    afterwards loads it from the cache in well under a second instead of compiling it for seconds: a
    server starts it for the variants not yet cached, and for a variant a runtime change needs
    (``sitl.kernel_switch``), so that switching SIM_SENS_PRESET or CTL_ALLOC does not stall its loop. Nothing waits for the process; it ends by
    itself (exit code 0 when all compiled)."""
    params = [VARIANTS[v] if isinstance(v, str) else dict(v) for v in variants]
    code = f"from tiltsitl import core\nfor p in {params!r}: core.warm(p)"
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, preexec_fn=lambda: os.nice(nice))
