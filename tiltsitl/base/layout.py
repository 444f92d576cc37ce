"""Column layouts of the flat float64 arrays that the compiled simulation core reads and writes.

The core (``tiltsitl.core``) steps many vehicles at once; each vehicle is one row of a few
plain arrays so that numba can compile the loop. This module is the one place that names
the columns. Every slice is given as (start, stop); units are SI, frames as docs/frames.md says
(world NED, body FRD, quaternions scalar first, body to world).
"""

from __future__ import annotations

import collections
from types import MappingProxyType

import numpy as np


class Layout(tuple):
    """The columns of one array layout: ``LAYOUT.name`` is the field's first column (an int),
    ``LAYOUT["name"]`` the slice of all its columns, ``LAYOUT.size`` the row width.

    A layout is a namedtuple of first-column indices (built by ``layout``): numba freezes a global
    namedtuple of ints into compile-time constants, so ``OUT.quat`` names a column the same way in
    Python and in the compiled core."""

    __slots__ = ()
    size: int
    slices: MappingProxyType

    def __getitem__(self, key):
        if isinstance(key, str):
            return self.slices[key]
        return tuple.__getitem__(self, key)

    def names(self) -> list[str]:
        return list(self.slices)


def layout(name: str, *fields: tuple[str, int]) -> Layout:
    """A Layout of the fields (name, width), in declaration order."""
    slices: dict[str, slice] = {}
    start = 0
    for field, width in fields:
        slices[field] = slice(start, start + width)
        start += width
    clash = set(slices) & (set(dir(Layout)) | set(Layout.__annotations__))
    if clash:
        raise ValueError(f"layout {name}: field names {sorted(clash)} clash with the Layout's own attributes")
    columns = collections.namedtuple(name, list(slices))
    cls = type(name, (Layout, columns), {"__slots__": (), "size": start, "slices": MappingProxyType(slices),
                                         "__module__": __name__})
    return cls(*(s.start for s in slices.values()))


# --- vehicle state x: what the rigid body and its actuators remember ------------------------
STATE = layout("STATE",
    ("pos_ned_m", 3),        # p, world NED
    ("vel_ned_m_s", 3),      # v, world NED
    ("quat", 4),             # q = [w, x, y, z], body FRD -> world NED
    ("omega_frd_rad_s", 3),  # angular velocity, body FRD
    ("motor_rad_s", 4),      # actual motor speeds n_1..n_4 (differ from commands with motor lag)
    ("tilt_rad", 4),         # actual tilt angles alpha_1..alpha_4 (differ with servo lag)
)

# --- controller state c: the observers and the baseline's integrators -----------------------
CTRL = layout("CTRL",
    ("eso_f_z1", 3),   # xi_hat_1: estimated velocity, world, m/s          (eq. 19)
    ("eso_f_z2", 3),   # xi_hat_2: estimated total disturbance, world, m/s^2 (eq. 19)
    ("eso_m_z1", 3),   # zeta_hat_1: estimated body rate, rad/s             (eq. 27)
    ("eso_m_z2", 3),   # zeta_hat_2: estimated total disturbance, rad/s^2   (eq. 27)
    ("pid_int_v", 3),  # baseline PID: integral of the velocity error, m
    ("pid_int_w", 3),  # baseline PID: integral of the rate error, rad
    # the state estimator's prediction for the next step (control/estimator.py); the truth while
    # SIM_SENS_PRESET is 0, so that turning the sensors on starts it from the state
    ("est_pos_ned_m", 3),
    ("est_vel_ned_m_s", 3),
    ("est_quat", 4),
    ("est_step", 1),   # the control step (time x rate) that prediction is for
    # a user controller's own memory (control/user.py: the contract's ``memory``), zero at the start and
    # while disarmed; appended so that no column of the built-in controllers moves
    ("ctl_mem", 32),
    ("ctl_fault", 1),  # 1: the user controller gave a NaN or inf wrench; the vehicle's motors are stopped
    ("ctl_fault_s", 1),  # s, when it did
)

# --- one setpoint row: what the vehicle is asked to track at one control step --------------
# pos_mode: 0 position (+ optional velocity/acceleration feed-forward), 1 velocity, 2 acceleration,
# 3 altitude: the acceleration commanded horizontally (x, y), the position held vertically (z, with its
# velocity/acceleration feed-forward); PX4's altitude mode (ALTCTL) and nothing holds the vehicle's place
# att_mode: 0 attitude (+ optional body-rate feed-forward), 1 body rates only
SETPOINT = layout("SETPOINT",
    ("pos_ned_m", 3),
    ("vel_ned_m_s", 3),
    ("acc_ned_m_s2", 3),
    ("quat", 4),              # desired attitude q_d
    ("omega_frd_rad_s", 3),   # desired body rate of the reference frame (feed-forward / rate mode)
    ("omega_dot_rad_s2", 3),  # its derivative
    ("pos_mode", 1),
    ("att_mode", 1),
)
POS_MODE_POSITION, POS_MODE_VELOCITY, POS_MODE_ACCELERATION, POS_MODE_ALTITUDE = 0, 1, 2, 3
ATT_MODE_ATTITUDE, ATT_MODE_RATES = 0, 1


def hold_setpoint(pos_ned_m=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0)) -> np.ndarray:
    """A single setpoint row: hold this position (NED, m) and attitude (body to NED, [w, x, y, z])."""
    s = np.zeros(SETPOINT.size)
    s[SETPOINT["pos_ned_m"]] = pos_ned_m
    s[SETPOINT["quat"]] = quat
    return s


# --- one output (telemetry) row: a snapshot of a control step, what the telemetry sends ------
OUT = layout("OUT",
    ("time_s", 1),
    ("pos_ned_m", 3),
    ("vel_ned_m_s", 3),
    ("acc_ned_m_s2", 3),          # the free body's acceleration, world (the ground's reaction not in it:
                                  # telemetry.messages.held_acceleration_ned adds it for the IMU messages)
    ("quat", 4),
    ("omega_frd_rad_s", 3),
    ("motor_rad_s", 4),           # actual motor speeds
    ("tilt_rad", 4),              # actual tilt angles
    ("sp_pos_ned_m", 3),          # position target (NaN where the mode ignores it)
    ("sp_vel_ned_m_s", 3),        # velocity the position loop asked for, v_d (eq. 15)
    ("sp_quat", 4),               # attitude target q_d
    ("sp_omega_frd_rad_s", 3),    # rate the attitude loop asked for, omega_d (eq. 23)
    ("cmd_force_ned_n", 3),       # F_d requested by the position controller, world (eq. 17)
    ("cmd_moment_frd_nm", 3),     # M_d requested by the attitude controller, body (eq. 25)
    ("lost_force_frd_n", 3),      # requested minus applied body force after saturation
    ("lost_moment_frd_nm", 3),    # requested minus applied moment after saturation
    ("eso_force_ned_n", 3),       # m * xi_hat_2: the observer's disturbance force, world
    ("eso_moment_frd_nm", 3),     # J * zeta_hat_2: the observer's disturbance moment, body
    ("dist_force_ned_n", 3),      # the simulated true disturbance force, world
    ("dist_moment_frd_nm", 3),    # the simulated true disturbance moment, body
    ("saturated", 1),             # 1.0 when any actuator command was clipped at this step
    ("on_ground", 1),             # 1.0 when the ground holds the vehicle
    # What the observers estimate (as m * xi_hat_2 and J * zeta_hat_2), the true value: everything in the
    # body's motion that the nominal model does not explain. Force, world: external + mass mismatch;
    # moment, body: external + inertia mismatch + the gyroscopic term omega x J omega.
    ("total_dist_force_ned_n", 3),    # m_nom v_dot - F_applied - m_nom g e_3
    ("total_dist_moment_frd_nm", 3),  # J_nom omega_dot - M_applied
    # what the controllers saw at this step: the estimator's (SIM_SENS_PRESET 1, 2) or the truth (0)
    ("est_pos_ned_m", 3),
    ("est_vel_ned_m_s", 3),
    ("est_quat", 4),
    ("est_omega_frd_rad_s", 3),   # the gyroscope's reading
)
