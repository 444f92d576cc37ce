"""An output row is one instant: the motor speeds and tilts it shows are the ones that make its wrench.

Row k's commanded wrench minus its lost wrench is what the rotors apply over step k; the rotor
frames (eqs. 6, 10, 11) turn the row's own motor speeds and tilts into that wrench. A log that showed
the actuators one control step late would miss by a whole step's change of the commands.
"""

from __future__ import annotations

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import DIST_PAPER
from tiltsitl.plant import dynamics

AF = airframe.load()


@pytest.mark.parametrize("params", [{"SIM_DIST_TYPE": DIST_PAPER}, {"SIM_MOT_FAIL": 2, "SIM_DIST_TYPE": DIST_PAPER}])
def test_the_row_shows_the_actuators_of_its_own_wrench(params):
    fleet = core.Fleet.create(AF, params)
    sp = core.hold_setpoint((0.0, 0.0, -3.0), m3.quat_from_euler(*np.radians([10.0, 15.0, 20.0])))
    log = fleet.advance(0.5, sp, log_hz=1000.0)[0]
    row = fleet.row[0]
    worst, change = 0.0, 0.0
    for k in range(1, log.shape[0]):
        r = log[k]
        F_d_frd = m3.rotate_inv(r[OUT["quat"]], r[OUT["cmd_force_ned_n"]])
        applied = np.r_[np.array(F_d_frd) - r[OUT["lost_force_frd_n"]], r[OUT["cmd_moment_frd_nm"]] - r[OUT["lost_moment_frd_nm"]]]
        F, M = dynamics.rotor_wrench(row, r[OUT["motor_rad_s"]], r[OUT["tilt_rad"]])
        worst = max(worst, np.abs(np.r_[F, M] - applied).max())
        F0, M0 = dynamics.rotor_wrench(row, log[k - 1][OUT["motor_rad_s"]], log[k - 1][OUT["tilt_rad"]])
        change = max(change, np.abs(np.r_[F0, M0] - applied).max())
    assert worst < 1e-9
    assert change > 1e-3  # the commands move from step to step: a row one step late would be caught


def differenced(params: dict, first: int, dt: float = 1e-3):
    """Case c's attitude step under ``params`` logged every step for 2 s: (log, rows k from ``first`` on,
    m_nom (v_{k+1} - v_k) / dt - F_applied - m_nom g e_3, J_nom (omega_{k+1} - omega_k) / dt - M_applied),
    the applied wrench being the logged command minus what saturation lost; k and k + 1 airborne."""
    fleet = core.Fleet.create(AF, {"SIM_DIST_TYPE": DIST_PAPER, **params})
    sp = core.hold_setpoint((0.0, 0.0, -3.0), m3.quat_from_euler(*np.radians([10.0, 15.0, 20.0])))
    log = fleet.advance(2.0, sp, log_hz=1.0 / dt)[0]
    m, J, g = AF.mass_kg, np.array(AF.inertia_kg_m2), AF.gravity_m_s2
    air = log[:, OUT["on_ground"]] == 0.0
    k = np.arange(first, log.shape[0] - 1)
    assert np.all(air[k]) and np.all(air[k + 1])
    lost_ned = np.array([m3.rotate(q, f) for q, f in zip(log[k][:, OUT["quat"]], log[k][:, OUT["lost_force_frd_n"]])])
    F_app = log[k][:, OUT["cmd_force_ned_n"]] - lost_ned
    M_app = log[k][:, OUT["cmd_moment_frd_nm"]] - log[k][:, OUT["lost_moment_frd_nm"]]
    v, w = log[:, OUT["vel_ned_m_s"]], log[:, OUT["omega_frd_rad_s"]]
    F_fd = m * (v[k + 1] - v[k]) / dt - F_app - m * g * np.array([0.0, 0.0, 1.0])
    M_fd = J * (w[k + 1] - w[k]) / dt - M_app
    return log, k, F_fd, M_fd


def test_total_disturbance_columns_against_a_finite_difference_of_the_logged_state():
    """m_nom (v_{k+1} - v_k) / dt - F_applied - m_nom g e_3 and J_nom (omega_{k+1} - omega_k) / dt - M_applied,
    from the log alone, are the rows' total disturbances up to the change over one step; with the mass and
    inertia mismatched they differ from the external disturbance alone (by 11 N and 0.009 N m here)."""
    log, k, F_fd, M_fd = differenced({"SIM_MASS_SCALE": 1.3, "SIM_J_SCALE": 1.5}, 200)
    F_col, M_col = log[k][:, OUT["total_dist_force_ned_n"]], log[k][:, OUT["total_dist_moment_frd_nm"]]
    np.testing.assert_allclose(F_col, F_fd, rtol=0, atol=0.05)
    np.testing.assert_allclose(M_col, M_fd, rtol=0, atol=1e-3)  # measured: 0.0065 N and 1e-4 N m
    assert np.abs(F_col - log[k][:, OUT["dist_force_ned_n"]]).max() > 1.0    # not the external force alone
    assert np.abs(M_col - log[k][:, OUT["dist_moment_frd_nm"]]).max() > 5e-3  # nor the external moment (9e-3)


def test_total_disturbance_columns_follow_the_rotors_when_the_actuators_lag():
    """With 20 ms motor and servo lags the rotors make another wrench than the applied command the
    observers are fed: the total disturbance holds that difference (0.51 N in the first two seconds here;
    the columns missed it by as much when they took the command for the rotors' wrench)
    and the columns still equal the finite difference of the logged state."""
    log, k, F_fd, M_fd = differenced({"SIM_MOT_TC": 0.02, "SIM_SRV_TC": 0.02}, 500)
    np.testing.assert_allclose(log[k][:, OUT["total_dist_force_ned_n"]], F_fd, rtol=0, atol=0.02)
    # measured: 0.0013 N and 1.3e-4 N m (0.51 N and 0.0097 N m when the columns ignored the lag)
    np.testing.assert_allclose(log[k][:, OUT["total_dist_moment_frd_nm"]], M_fd, rtol=0, atol=1e-3)
    assert np.abs(F_fd - log[k][:, OUT["dist_force_ned_n"]]).max() > 0.1   # the lag's part is there to miss


def test_the_acceleration_column_is_the_bodys_own_when_the_actuators_lag():
    """With 20 ms motor and servo lags, the row's acceleration is the body's (eq. 5 under the wrench the
    rotors make at the row's actuators), not the command's: it equals the central difference of the logged
    velocity, (v_{k+1} - v_{k-1}) / 2 dt, within what the step size leaves. Over step k the rotors hold the
    row's wrench, so the central difference is the mean of steps k-1 and k: it differs from a_k by half the
    change between the two, |a_k - a_{k-1}| / 2, and by the drift within a step, below dt times
    |omega| |a - g e_3 - F_dist / m| (the held body-frame thrust turning with the body) plus |dF_dist/dt| / m
    (sqrt(3) for case c's force, eq. 55), with a factor 2 to spare. Measured: 0.006 m/s^2 at most; the
    command's acceleration missed it by 0.23 m/s^2, far outside."""
    params = {"SIM_DIST_TYPE": DIST_PAPER, "SIM_MOT_TC": 0.02, "SIM_SRV_TC": 0.02}
    fleet = core.Fleet.create(AF, params)
    dt = 1.0 / fleet.row[0, core.ROW.CTL_RATE_HZ]
    assert fleet.row[0, core.ROW.SIM_PHYS_MULT] == 1  # one RK4 step a control step: the wrench held over each
    sp = core.hold_setpoint((0.0, 0.0, -3.0), m3.quat_from_euler(*np.radians([10.0, 15.0, 20.0])))
    log = fleet.advance(2.0, sp, log_hz=1.0 / dt)[0]
    k = np.arange(500, log.shape[0] - 1)   # past the climb from rest: airborne throughout
    assert np.all(log[k[0] - 1:, OUT["on_ground"]] == 0.0)
    v, a = log[:, OUT["vel_ned_m_s"]], log[:, OUT["acc_ned_m_s2"]]
    central = (v[k + 1] - v[k - 1]) / (2.0 * dt)
    thrust = a[k] - AF.gravity_m_s2 * np.array([0.0, 0.0, 1.0]) - log[k][:, OUT["dist_force_ned_n"]] / AF.mass_kg
    drift = dt * (np.linalg.norm(log[k][:, OUT["omega_frd_rad_s"]], axis=1) * np.linalg.norm(thrust, axis=1)
                  + np.sqrt(3.0))
    bound = 0.5 * np.linalg.norm(a[k] - a[k - 1], axis=1) + 2.0 * drift
    err = np.linalg.norm(a[k] - central, axis=1)
    assert np.all(err <= bound), (err.max(), bound[np.argmax(err - bound)])
    assert bound.max() < 0.05   # a test with teeth: the lag's part (0.23 m/s^2) does not fit in it
    # the lag matters here: the rotors' wrench is not the command's (the applied acceleration differs by more)
    lost_ned = np.array([m3.rotate(q, f) for q, f in zip(log[k][:, OUT["quat"]], log[k][:, OUT["lost_force_frd_n"]])])
    commanded = (log[k][:, OUT["cmd_force_ned_n"]] - lost_ned + log[k][:, OUT["dist_force_ned_n"]]) / AF.mass_kg
    assert np.abs(commanded[:, 2] + AF.gravity_m_s2 - central[:, 2]).max() > 0.1
