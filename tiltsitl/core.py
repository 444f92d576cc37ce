"""The simulation core: N vehicles, each with its controller, allocation and physics, stepped at once.

One compiled function (``_advance``) advances one vehicle by a number of control periods:
setpoint -> outer loops -> ESO-PD (or PID) inner loops -> allocation with saturation ->
actuators -> RK4 rigid-body physics with disturbances and the ground. ``advance`` runs it
over every vehicle (in parallel threads for large batches), so a single vehicle, the SITL,
the headless runner and a 16384-vehicle sweep share the same arithmetic bit for bit.

The core holds no sockets, clocks or files: arrays in, arrays out (layouts in ``layout.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from tiltsitl.allocation import constrained
from tiltsitl.allocation.linear import allocate
from tiltsitl.base import math3d as m3
from tiltsitl.base.airframe import Airframe
from tiltsitl.base.layout import ATT_MODE_ATTITUDE, CTRL, OUT, POS_MODE_ACCELERATION, POS_MODE_POSITION, SETPOINT, STATE
from tiltsitl.base.params import AIRFRAME_COLUMNS, ALLOC_CONSTRAINED, BY_NAME, CTL_PID, ROW, defaults, validated
from tiltsitl.control.inner import eso_step, integrate_unless_lost, pd_law
from tiltsitl.control.outer import attitude_loop, position_loop
from tiltsitl.plant.disturbance import disturbance, disturbance_rk4, rk4_rotations
from tiltsitl.plant.dynamics import first_order, ground_contact, rk4_step, rotor_wrench

S, C, P, O, SP = STATE.col, CTRL.col, ROW.col, OUT.col, SETPOINT.col  # column indices for the kernel
OUT_SIZE = OUT.size
# Runtime columns after the parameters:
ARMED = ROW.size        # 1.0 armed, 0.0 disarmed (motors stopped, observers reset)
DIST_T0 = ROW.size + 1  # s, the simulation time at which the disturbance profile's clock reads zero
ROW_SIZE = ROW.size + 2


@nb.njit(cache=True, nogil=True)
def _tup3(a, i):
    return (a[i], a[i + 1], a[i + 2])


@nb.njit(cache=True, nogil=True)
def _put(a, i, v):
    for j in range(len(v)):
        a[i + j] = v[j]


@nb.njit(cache=True, nogil=True)
def _advance(x, c, row, pinv, sp, sp_t0, sp_dt, t0, n_steps, log_every, out, log):
    """Advance one vehicle (state x, controller c, parameter row) by ``n_steps`` control periods from
    time t0. Setpoint row j = (t - sp_t0) / sp_dt of ``sp`` (held after the last). Writes the output row
    of the last step into ``out`` and, when log_every > 0, every log_every-th step into ``log``."""
    dt = 1.0 / row[P.CTL_RATE_HZ]
    mult = int(row[P.SIM_PHYS_MULT])
    h = dt / mult
    m_nom, g = row[P.mass_kg], row[P.gravity_m_s2]
    J_nom = _tup3(row, P.inertia_kg_m2)
    m_true = m_nom * row[P.SIM_MASS_SCALE]
    js = row[P.SIM_J_SCALE]
    J_true = (J_nom[0] * js, J_nom[1] * js, J_nom[2] * js)
    kf = row[P.kf_n_s2]
    failed = int(row[P.SIM_MOT_FAIL])
    pinv_k = pinv[failed]
    pid = int(row[P.CTL_TYPE]) == CTL_PID
    alloc_constrained = int(row[P.CTL_ALLOC]) == ALLOC_CONSTRAINED
    armed = row[ARMED] != 0.0
    td = row[DIST_T0]  # the disturbance profiles run on their own clock, t - td
    ff_vel, ff_rate = row[P.CTL_FF_VEL] != 0.0, row[P.CTL_FF_RATE] != 0.0
    K, k_q = _tup3(row, P.POS_K_X), row[P.ATT_K_Q]
    kvp, kvd = _tup3(row, P.VEL_KP_X), _tup3(row, P.VEL_KD_X)
    kwp, kwd = _tup3(row, P.RATE_KP_X), _tup3(row, P.RATE_KD_X)
    fb1, fb2, mb1, mb2 = row[P.ESO_F_B1], row[P.ESO_F_B2], row[P.ESO_M_B1], row[P.ESO_M_B2]
    ki_v, ki_w = row[P.PID_VEL_KI], row[P.PID_RATE_KI]
    tc_m, tc_s = row[P.SIM_MOT_TC], row[P.SIM_SRV_TC]
    ideal = tc_m <= 0.0 and tc_s <= 0.0  # actuators follow their commands at once

    p, v, w = _tup3(x, S.pos_ned_m), _tup3(x, S.vel_ned_m_s), _tup3(x, S.omega_frd_rad_s)
    q = (x[S.quat], x[S.quat + 1], x[S.quat + 2], x[S.quat + 3])
    n_act = x[S.motor_rad_s:S.motor_rad_s + 4]
    tilt_act = x[S.tilt_rad:S.tilt_rad + 4]
    zf1, zf2 = _tup3(c, C.eso_f_z1), _tup3(c, C.eso_f_z2)
    zm1, zm2 = _tup3(c, C.eso_m_z1), _tup3(c, C.eso_m_z2)
    iv, iw = _tup3(c, C.pid_int_v), _tup3(c, C.pid_int_w)

    n_cmd = np.zeros(4)
    tilt_cmd = np.zeros(4)
    wrench = np.zeros(6)
    n_sp = sp.shape[0]
    rot = rk4_rotations(h)
    for k in range(n_steps):
        t = t0 + k * dt
        j = int((t - sp_t0) / sp_dt + 1e-6)
        j = 0 if j < 0 else (n_sp - 1 if j >= n_sp else j)
        s = sp[j]
        pos_mode, att_mode = int(s[SP.pos_mode]), int(s[SP.att_mode])
        v_ref, a_ref = _tup3(s, SP.vel_ned_m_s), _tup3(s, SP.acc_ned_m_s2)
        w_ref, w_ref_dot = _tup3(s, SP.omega_frd_rad_s), _tup3(s, SP.omega_dot_rad_s2)
        p_d = _tup3(s, SP.pos_ned_m)
        q_d = (s[SP.quat], s[SP.quat + 1], s[SP.quat + 2], s[SP.quat + 3])

        # --- outer loops (eqs. 15, 22-23) ---
        if pos_mode == POS_MODE_POSITION:
            v_d, v_d_dot = position_loop(K, p_d, v_ref, a_ref, p, v, ff_vel)
        else:
            v_d, v_d_dot = v_ref, a_ref
        if att_mode == ATT_MODE_ATTITUDE:
            w_d, w_d_dot = attitude_loop(k_q, q_d, w_ref, w_ref_dot, q, w, ff_rate)
        else:
            w_d, w_d_dot = w_ref, w_ref_dot
        v_e, w_e = m3.sub(v_d, v), m3.sub(w_d, w)

        # --- inner loops (eqs. 16-17, 20, 24-25, 28) ---
        F0 = a_ref if pos_mode == POS_MODE_ACCELERATION else pd_law(kvp, kvd, v_e, v_d_dot)
        M0 = pd_law(kwp, kwd, w_e, w_d_dot)
        if pid:
            F_d = (m_nom * (F0[0] + ki_v * iv[0]), m_nom * (F0[1] + ki_v * iv[1]),
                   m_nom * (F0[2] + ki_v * iv[2] - g))
            M_d = (J_nom[0] * (M0[0] + ki_w * iw[0]), J_nom[1] * (M0[1] + ki_w * iw[1]),
                   J_nom[2] * (M0[2] + ki_w * iw[2]))
        else:
            F_d = (m_nom * (F0[0] - zf2[0]), m_nom * (F0[1] - zf2[1]), m_nom * (F0[2] - g - zf2[2]))
            M_d = (J_nom[0] * (M0[0] - zm2[0]), J_nom[1] * (M0[1] - zm2[1]), J_nom[2] * (M0[2] - zm2[2]))
        if not armed:
            F_d, M_d = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

        # --- allocation (eqs. 35-37) and the wrench actually applied ---
        F_d_frd = m3.rotate_inv(q, F_d)
        _put(wrench, 0, F_d_frd)
        _put(wrench, 3, M_d)
        if alloc_constrained:  # rotor limits as constraints, moment before force
            saturated = constrained.allocate(pinv_k, wrench, kf, row[P.motor_min_rad_s], row[P.motor_max_rad_s],
                                             row[P.tilt_min_rad], row[P.tilt_max_rad], failed, row[P.CTL_ALLOC_WF],
                                             row[P.CTL_ALLOC_WM], n_cmd, tilt_cmd)
        else:
            saturated = allocate(pinv_k, wrench, kf, row[P.motor_min_rad_s], row[P.motor_max_rad_s],
                                 row[P.tilt_min_rad], row[P.tilt_max_rad], failed, n_cmd, tilt_cmd)
        if not armed:
            n_cmd[:] = 0.0
            tilt_cmd[:] = 0.0
            saturated = False
        F_app_frd, M_app = rotor_wrench(row, n_cmd, tilt_cmd)
        F_app = m3.rotate(q, F_app_frd)
        if pid:  # conditional integration behind the constrained allocation: no wind-up while saturated
            iv = integrate_unless_lost(iv, v_e, dt, F_d, F_app, alloc_constrained)
            iw = integrate_unless_lost(iw, w_e, dt, M_d, M_app, alloc_constrained)

        # --- observers, fed with the applied wrench so that saturation does not wind them up ---
        if armed:
            zf1, zf2 = eso_step(zf1, zf2, v, (F_app[0] / m_nom, F_app[1] / m_nom, g + F_app[2] / m_nom),
                                fb1, fb2, dt)
            zm1, zm2 = eso_step(zm1, zm2, w, (M_app[0] / J_nom[0], M_app[1] / J_nom[1], M_app[2] / J_nom[2]),
                                mb1, mb2, dt)
        else:  # disarmed: observers track the state with no disturbance, integrators empty
            zf1, zf2, zm1, zm2 = v, (0.0, 0.0, 0.0), w, (0.0, 0.0, 0.0)
            iv, iw = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)

        write_log = log_every > 0 and k % log_every == 0
        if write_log or k == n_steps - 1:
            dF, dM = disturbance(row, t - td)
            out[O.time_s] = t
            _put(out, O.pos_ned_m, p)
            _put(out, O.vel_ned_m_s, v)
            _put(out, O.acc_ned_m_s2, ((F_app[0] + dF[0]) / m_true, (F_app[1] + dF[1]) / m_true,
                                       g + (F_app[2] + dF[2]) / m_true))
            _put(out, O.quat, q)
            _put(out, O.omega_frd_rad_s, w)
            _put(out, O.motor_rad_s, n_act)
            _put(out, O.tilt_rad, tilt_act)
            if pos_mode == POS_MODE_POSITION:
                _put(out, O.sp_pos_ned_m, p_d)
            else:
                _put(out, O.sp_pos_ned_m, (math.nan, math.nan, math.nan))
            _put(out, O.sp_vel_ned_m_s, v_d)
            if att_mode == ATT_MODE_ATTITUDE:
                _put(out, O.sp_quat, q_d)
            else:
                _put(out, O.sp_quat, (math.nan, math.nan, math.nan, math.nan))
            _put(out, O.sp_omega_frd_rad_s, w_d)
            _put(out, O.cmd_force_ned_n, F_d)
            _put(out, O.cmd_moment_frd_nm, M_d)
            _put(out, O.lost_force_frd_n, m3.sub(F_d_frd, F_app_frd))
            _put(out, O.lost_moment_frd_nm, m3.sub(M_d, M_app))
            _put(out, O.eso_force_ned_n, m3.scale(m_nom, zf2))
            _put(out, O.eso_moment_frd_nm, (J_nom[0] * zm2[0], J_nom[1] * zm2[1], J_nom[2] * zm2[2]))
            _put(out, O.dist_force_ned_n, dF)
            _put(out, O.dist_moment_frd_nm, dM)
            out[O.saturated] = 1.0 if saturated else 0.0
            out[O.on_ground] = 1.0 if ground_contact(p, v, w)[3] else 0.0  # the state this row shows
            if write_log:
                r = k // log_every
                if r < log.shape[0]:
                    log[r, :] = out

        # --- actuators and physics, held commands over ``mult`` RK4 steps ---
        for sub in range(mult):
            ts = t + sub * h - td  # on the disturbance clock
            for i in range(4):
                n_act[i] = first_order(n_act[i], n_cmd[i], h, tc_m)
                tilt_act[i] = first_order(tilt_act[i], tilt_cmd[i], h, tc_s)
            if ideal:  # n_act, tilt_act == n_cmd, tilt_cmd: the wrench is the applied one
                F_b, M_b = F_app_frd, M_app
            else:
                F_b, M_b = rotor_wrench(row, n_act, tilt_act)
            d0, d_half, d1 = disturbance_rk4(row, ts, h, rot)
            p, v, q, w = rk4_step(p, v, q, w, F_b, M_b, d0, d_half, d1, m_true, J_true, g, h)
            p, v, w, _ = ground_contact(p, v, w)

    _put(x, S.pos_ned_m, p)
    _put(x, S.vel_ned_m_s, v)
    _put(x, S.quat, q)
    _put(x, S.omega_frd_rad_s, w)
    _put(c, C.eso_f_z1, zf1)
    _put(c, C.eso_f_z2, zf2)
    _put(c, C.eso_m_z1, zm1)
    _put(c, C.eso_m_z2, zm2)
    _put(c, C.pid_int_v, iv)
    _put(c, C.pid_int_w, iw)


@nb.njit(cache=True, nogil=True)
def _advance_serial(x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log):
    for i in range(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log)


@nb.njit(cache=True, nogil=True, parallel=True)
def _advance_parallel(x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log):
    for i in nb.prange(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log)


@nb.njit(cache=True, nogil=True)
def _advance_each_serial(x, c, row, pinv, sp, t0, duration, out):
    for i in range(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp[i:i + 1], t0, 1.0, t0, duration, 0.0, out, np.empty((0, 0, OUT_SIZE)))


@nb.njit(cache=True, nogil=True, parallel=True)
def _advance_each_parallel(x, c, row, pinv, sp, t0, duration, out):
    for i in nb.prange(x.shape[0]):
        _advance_one(i, x, c, row, pinv, sp[i:i + 1], t0, 1.0, t0, duration, 0.0, out, np.empty((0, 0, OUT_SIZE)))


@nb.njit(cache=True, nogil=True)
def _advance_one(i, x, c, row, pinv, sp, sp_t0, sp_dt, t0, duration, log_hz, out, log):
    rate = row[i, P.CTL_RATE_HZ]
    n_steps = int(round(duration * rate))
    log_every = int(round(rate / log_hz)) if log_hz > 0.0 else 0
    o = out[i] if out.shape[0] > 0 else np.empty(OUT_SIZE)
    lg = log[i] if log.shape[0] > 0 else np.empty((0, OUT_SIZE))
    _advance(x[i], c[i], row[i], pinv, sp, sp_t0, sp_dt, t0, n_steps, log_every, o, lg)


# ----------------------------------------------------------------------------------------------
# The Python side: building parameter rows and initial states, and a small object around them.

PARALLEL_MIN_VEHICLES = 8  # below this the thread pool's start-up costs more than it saves
# advance_each steps a swarm a few control periods at a time: the thread pool pays off only above this
# many vehicle-steps per call (below, its hand-over costs more, and far more on a busy machine)
PARALLEL_MIN_VEHICLE_STEPS = 20000


def parameter_row(airframe: Airframe, params: dict[str, float] | None = None) -> np.ndarray:
    """The core's parameter row for one vehicle: the airframe, then every parameter (user units
    converted by their scale), then the armed flag (1). Unknown names and bad values raise ParamError."""
    values = defaults()
    values["SIM_MOT_TC"] = airframe.motor_time_constant_s
    values["SIM_SRV_TC"] = airframe.servo_time_constant_s
    values.update(validated(params or {}))
    row = np.empty(ROW_SIZE)
    for name, _ in AIRFRAME_COLUMNS:  # named as the Airframe's fields
        row[ROW[name]] = getattr(airframe, name)

    for name, value in values.items():
        prm = BY_NAME[name]
        if prm.in_row:
            row[ROW[name]] = value * prm.scale
    row[ARMED] = 1.0
    row[DIST_T0] = 0.0
    return row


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
    return x, c


def hold_setpoint(pos_ned_m=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """A single setpoint row: hold this position and attitude."""
    s = np.zeros(SETPOINT.size)
    s[SETPOINT["pos_ned_m"]] = pos_ned_m
    s[SETPOINT["quat"]] = quat
    return s


@dataclass
class Fleet:
    """N vehicles of one airframe: state ``x`` (N, STATE), controllers ``c`` (N, CTRL), parameter rows
    ``row`` (N, ROW_SIZE), and the time ``t`` (s) they have reached. ``advance`` moves them all."""

    airframe: Airframe
    x: np.ndarray
    c: np.ndarray
    row: np.ndarray
    t: float = 0.0

    def __post_init__(self):
        self.pinv = constrained.allocation_tables(self.airframe)  # A^+ over A^T, per failed motor
        self.out = np.zeros((self.x.shape[0], OUT.size))

    @classmethod
    def create(cls, airframe: Airframe, params: list[dict[str, float]] | dict[str, float] | None = None,
               n: int | None = None, pos_ned_m=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> "Fleet":
        """``params``: one dict for every vehicle (with ``n``), or one dict per vehicle."""
        plist = params if isinstance(params, list) else [params or {}] * (n or 1)
        rows = np.stack([parameter_row(airframe, p) for p in plist])
        x0, c0 = initial_state(pos_ned_m, quat)
        return cls(airframe, np.tile(x0, (len(plist), 1)), np.tile(c0, (len(plist), 1)), rows)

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
            log = np.empty((0, 0, OUT.size))
        out = self.out if keep_out else np.empty((0, OUT.size))
        fn = _advance_parallel if self.n >= PARALLEL_MIN_VEHICLES else _advance_serial
        fn(self.x, self.c, self.row, self.pinv, sp, float(self.t if sp_t0 is None else sp_t0), float(sp_dt),
           float(self.t), float(duration_s), float(log_hz), out, log)
        self.t += duration_s
        return log if log_hz > 0 else None

    def advance_each(self, duration_s: float, setpoints: np.ndarray) -> None:
        """Advance every vehicle by ``duration_s``, vehicle i holding its own setpoint row
        ``setpoints[i]`` ((N, SETPOINT.size): N independent vehicles, as a swarm flies them)."""
        sp = np.ascontiguousarray(setpoints, dtype=float)
        if sp.shape != (self.n, SETPOINT.size):
            raise ValueError(f"setpoints need shape ({self.n}, {SETPOINT.size}), got {sp.shape}")
        work = self.n * duration_s * float(np.max(self.row[:, P.CTL_RATE_HZ]))
        fn = _advance_each_parallel if work >= PARALLEL_MIN_VEHICLE_STEPS else _advance_each_serial
        fn(self.x, self.c, self.row, self.pinv, sp, float(self.t), float(duration_s), self.out)
        self.t += duration_s


def _ends_on_sample(duration_s: float, log_hz: float) -> bool:
    """A run of duration T logs samples at 0, 1/f, ... strictly before T (the state at T is the next call's)."""
    return abs(duration_s * log_hz - round(duration_s * log_hz)) < 1e-9
