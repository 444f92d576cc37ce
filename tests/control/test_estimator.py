"""The state estimator (control/estimator.py) inside the compiled core, against independent facts: with zero
noise it returns the truth; with a constant IMU bias its steady-state error is the closed form of the
linear filter's fixed point (worked out by hand below); with white noise its error variance on a vehicle
standing still is the stationary solution of the discrete Lyapunov equation of the error dynamics; a
delayed measurement first moves the estimate exactly ``delay`` steps later (cross-correlation with the
noise the generator drew)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import linalg

from tiltsitl import core
from tiltsitl.base import airframe, noise
from tiltsitl.base.layout import OUT
from tiltsitl.base.params import ROW
from tiltsitl.plant import sensors

AF = airframe.load()
RATE = 1000.0
DT = 1.0 / RATE
QUIET = {name: 0.0 for name in ("SIM_GYR_ND", "SIM_GYR_BIAS", "SIM_ACC_ND", "SIM_ACC_BIAS", "SIM_POS_ND",
                                "SIM_ATT_ND", "SIM_POS_DELAY")}


def standing(params: dict, duration_s: float) -> np.ndarray:
    """The log at every control step of a disarmed vehicle standing level on the ground, mocap preset."""
    f = core.Fleet.create(AF, {"SIM_SENS_PRESET": 1, **QUIET, **params})
    f.row[0, ROW.armed] = 0.0
    return f.advance(duration_s, core.hold_setpoint(), log_hz=RATE)[0]


def errors(log: np.ndarray, name: str, truth: str) -> np.ndarray:
    return log[:, OUT[name]] - log[:, OUT[truth]]


def test_zero_noise_estimate_is_the_truth():
    """Standing: exactly. Flying case c's disturbances with the estimator in the loop: attitude and rate
    to rounding; position within 1e-7 m and velocity 1e-5 m/s (the prediction takes the position increment
    as dt v + dt^2 a / 2 from the IMU's mean acceleration; the true path differs by O(dt^3 jerk))."""
    log = standing({"SIM_POS_DELAY": 0.004}, 0.5)
    for est, truth in (("est_pos_ned_m", "pos_ned_m"), ("est_vel_ned_m_s", "vel_ned_m_s"), ("est_quat", "quat")):
        assert np.abs(errors(log, est, truth)).max() < 1e-12
    f = core.Fleet.create(AF, {"SIM_SENS_PRESET": 1, **QUIET, "SIM_DIST_TYPE": 1})
    log = f.advance(2.0, core.hold_setpoint((0.0, 0.0, -1.0)), log_hz=RATE)[0]
    assert np.abs(log[-1, OUT["pos_ned_m"]] - [0.0, 0.0, -1.0]).max() < 0.01   # it flew
    assert np.abs(errors(log, "est_quat", "quat")).max() < 1e-12
    assert np.abs(errors(log, "est_omega_frd_rad_s", "omega_frd_rad_s")).max() < 1e-12
    assert np.abs(errors(log, "est_pos_ned_m", "pos_ned_m")).max() < 1e-7
    assert np.abs(errors(log, "est_vel_ned_m_s", "vel_ned_m_s")).max() < 1e-5


def bias_run(params: dict):
    """(log, the drawn biases as a Sensors tuple) of a vehicle standing still with these biases."""
    log = standing(params, 2.0)
    sens = sensors.sensors_of(core.parameter_row(AF, {"SIM_SENS_PRESET": 1, **QUIET, **params}), 0)
    return log, sens


def test_accelerometer_bias_steady_state_error_is_the_closed_form():
    """Per axis, prediction then correction with k1 = 2 zeta w dt, k2 = w^2 dt. Accelerometer bias b: at the
    fixed point the velocity correction k2 e_p^- cancels the bias's dt b, so the predicted position error
    is e_p^- = dt b / k2 = b / w^2; after correction e_p = (1 - k1) b / w^2, and from
    e_p^- = e_p + dt e_v + dt^2 b / 2 the velocity error e_v = k1 b / k2 - dt b / 2 = b (2 zeta / w - dt / 2)."""
    w = 30.0
    log, sens = bias_run({"SIM_ACC_BIAS": 0.2, "EST_POS_W": w, "SIM_SENS_SEED": 11})
    b = np.array(sens.acc_bias)   # level: the body's axes are the world's
    assert np.linalg.norm(b) > 0.1   # drawn, not zero
    zeta = sensors.EST_ZETA
    e_p = (1.0 - 2.0 * zeta * w * DT) * b / w**2
    e_v = b * (2.0 * zeta / w - DT / 2.0)
    np.testing.assert_allclose(errors(log, "est_pos_ned_m", "pos_ned_m")[-1], e_p, rtol=1e-6)
    np.testing.assert_allclose(errors(log, "est_vel_ned_m_s", "vel_ned_m_s")[-1], e_v, rtol=1e-6)


def test_gyroscope_bias_steady_state_error_is_the_closed_form():
    """Gyroscope bias b, k_a = w_a dt: the predicted attitude error e^- = dt b / k_a = b / w_a, after
    correction e = (1 - w_a dt) b / w_a (exact about one axis; about three the small angles couple at
    O(e^2), below 1e-3 of e here). The gravity the tilted estimate leaves in the acceleration is the
    position's business, not checked here."""
    wa = 20.0
    log, sens = bias_run({"SIM_GYR_BIAS": 0.5, "EST_ATT_W": wa, "SIM_SENS_SEED": 11})
    b = np.array(sens.gyr_bias)
    assert np.linalg.norm(b) > 1e-3
    q = log[-1, OUT["est_quat"]]
    rot = 2.0 * np.arctan2(np.linalg.norm(q[1:]), q[0]) * q[1:] / np.linalg.norm(q[1:])   # truth is level
    e = (1.0 - wa * DT) * b / wa
    np.testing.assert_allclose(rot, e, atol=1e-3 * np.abs(e).max())


def test_error_variance_standing_still_is_the_lyapunov_solution():
    """White position-measurement noise (sigma_p per step) and accelerometer noise (sigma_a), no bias, no
    gyro noise. Per axis the error after correction obeys x+ = (I - K H)(F x + G n_a) + K n_p with
    F = [[1, dt], [0, 1]], G = [dt^2/2, dt], H = [1, 0], K = [k1, k2]: its stationary covariance P solves
    P = A P A^T + sigma_a^2 B B^T + sigma_p^2 K K^T. The sample variances over 30 s (three axes, about a
    thousand correlation times each) within 12 % of P's diagonal."""
    w, pos_nd, acc_nd = 30.0, 2e-4, 2e-3
    log = standing({"SIM_POS_ND": pos_nd, "SIM_ACC_ND": acc_nd, "EST_POS_W": w, "SIM_SENS_SEED": 5}, 30.0)
    root = math.sqrt(RATE / 2.0)
    sigma_p, sigma_a = pos_nd * root, acc_nd * root
    k1, k2 = 2.0 * sensors.EST_ZETA * w * DT, w * w * DT
    F, G = np.array([[1.0, DT], [0.0, 1.0]]), np.array([[0.5 * DT * DT], [DT]])
    K, H = np.array([[k1], [k2]]), np.array([[1.0, 0.0]])
    IKH = np.eye(2) - K @ H
    A, B = IKH @ F, IKH @ G
    P = linalg.solve_discrete_lyapunov(A, sigma_a**2 * (B @ B.T) + sigma_p**2 * (K @ K.T))
    settled = slice(int(RATE), None)  # after the first second
    var_p = errors(log, "est_pos_ned_m", "pos_ned_m")[settled].var(axis=0)
    var_v = errors(log, "est_vel_ned_m_s", "vel_ned_m_s")[settled].var(axis=0)
    np.testing.assert_allclose(var_p, P[0, 0], rtol=0.12)
    np.testing.assert_allclose(var_v, P[1, 1], rtol=0.12)


@pytest.mark.parametrize("delay_s, steps", [(0.0, 0), (0.004, 4), (0.031, 31)])
def test_the_measurement_delay_is_whole_steps_by_cross_correlation(delay_s, steps):
    """Position noise alone. The draw of step k - d corrects the delayed horizon's estimate by k1 (position)
    and k2 (velocity), which the replay of d IMU steps carries to now: the error at step k holds
    (k1 + d dt k2) times that draw, plus the filter's memory of older ones. Cross-correlated with the draws
    the generator made (normal 6 of each step, the north position), the error is uncorrelated with draws
    fewer than d steps old, and its regression on the draw exactly d steps old is (k1 + d dt k2) sigma."""
    w, pos_nd, seed = 30.0, 1e-3, 3
    n = 40000
    log = standing({"SIM_POS_ND": pos_nd, "EST_POS_W": w, "SIM_POS_DELAY": delay_s, "SIM_SENS_SEED": seed},
                   n * DT)
    err = errors(log, "est_pos_ned_m", "pos_ned_m")[:, 0]
    drawn = noise.normals(seed, 0, 0, n * sensors.DRAWS_PER_STEP).reshape(n, sensors.DRAWS_PER_STEP)[:, 6]
    sigma = pos_nd * math.sqrt(RATE / 2.0)
    k1, k2 = 2.0 * sensors.EST_ZETA * w * DT, w * w * DT
    onset = (k1 + steps * DT * k2) * sigma

    def regression(lag):  # E[err_k n_(k-lag)] / E[n^2]
        return float(np.dot(err[lag + 100:], drawn[100:n - lag]) / np.dot(drawn[100:n - lag], drawn[100:n - lag]))

    bound = 5.0 * err.std() / math.sqrt(n)   # a regression coefficient's sampling scatter, 5 sigma
    for lag in range(steps):
        assert abs(regression(lag)) < bound
    assert regression(steps) == pytest.approx(onset, abs=bound)
    assert onset > 8.0 * bound   # the onset stands well out of the scatter
