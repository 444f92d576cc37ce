"""Reference trajectories against independent facts: finite differences, closed forms, eq. (3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import SETPOINT
from tiltsitl.reference import trajectory as tr

H = 1e-5  # finite-difference step, s

CIRCLE = tr.Circle(start_ned_m=(1.0, -2.0, -3.0), radius_m=5.0, period_s=20.0, start_s=5.0)
SWEEP = tr.AttitudeSweep(
    position_ned_m=(0.5, 0.0, -3.0),
    amplitude_rad=tuple(np.radians([20.0, 15.0, 45.0])),
    period_s=(8.0, 10.0, 16.0),
    attitude_rad=tuple(np.radians([5.0, -10.0, 30.0])),
    phase_rad=tuple(np.radians([0.0, 30.0, -60.0])),
    start_s=5.0,
    ramp_s=2.0,
)
SMOOTH = [CIRCLE, SWEEP, tr.Hold((0.0, 1.0, -2.0), (0.1, 0.2, 0.3))]
# times off every knot (circle start 5 s, sweep start 5 s and ramp end 7 s)
T = np.array([0.3, 4.2, 5.6, 6.1, 6.9, 7.4, 12.3, 19.7, 31.1, 44.4])


def col(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[:, SETPOINT[name]]


def central(spec, name: str, t: np.ndarray = T) -> np.ndarray:
    return (col(tr.setpoints(spec, t + H), name) - col(tr.setpoints(spec, t - H), name)) / (2 * H)


@pytest.mark.parametrize("spec", SMOOTH, ids=lambda s: s.kind)
def test_velocity_and_acceleration_are_the_derivatives_of_position(spec):
    rows = tr.setpoints(spec, T)
    np.testing.assert_allclose(central(spec, "pos_ned_m"), col(rows, "vel_ned_m_s"), atol=1e-7)
    np.testing.assert_allclose(central(spec, "vel_ned_m_s"), col(rows, "acc_ned_m_s2"), atol=1e-7)


@pytest.mark.parametrize("spec", SMOOTH, ids=lambda s: s.kind)
def test_omega_is_the_body_rate_of_the_reference(spec):
    """Two independent checks: q_dot = 1/2 q o (0, omega) (eq. 4), and S(omega) = R^T R_dot with R
    from eq. (3) written out."""
    rows = tr.setpoints(spec, T)
    q, omega = col(rows, "quat"), col(rows, "omega_frd_rad_s")
    q_dot = central(spec, "quat")
    half_q_omega = np.array([m3.qmul(tuple(qi), (0.0, *wi)) for qi, wi in zip(q, omega)]) / 2
    np.testing.assert_allclose(q_dot, half_q_omega, atol=1e-7)
    for ti, wi in zip(T, omega):
        r_minus, r_plus = (m3.rotation_matrix(col(tr.setpoints(spec, [ti + d]), "quat")[0]) for d in (-H, H))
        skew = m3.rotation_matrix(col(tr.setpoints(spec, [ti]), "quat")[0]).T @ (r_plus - r_minus) / (2 * H)
        np.testing.assert_allclose([skew[2, 1], skew[0, 2], skew[1, 0]], wi, atol=1e-6)
        np.testing.assert_allclose(skew, -skew.T, atol=1e-6)


@pytest.mark.parametrize("spec", SMOOTH, ids=lambda s: s.kind)
def test_omega_dot_is_the_derivative_of_omega(spec):
    rows = tr.setpoints(spec, T)
    np.testing.assert_allclose(central(spec, "omega_frd_rad_s"), col(rows, "omega_dot_rad_s2"), atol=1e-6)


@pytest.mark.parametrize("spec", [*SMOOTH, tr.Step((0, 0, -3), (0.2, 0.3, 0.4), 1.0)], ids=lambda s: s.kind)
def test_rows_are_position_and_attitude_mode_with_unit_quaternions(spec):
    rows = tr.setpoints(spec, np.linspace(0.0, 45.0, 4501))
    assert rows.shape == (4501, SETPOINT.size)
    assert np.all(np.isfinite(rows))
    np.testing.assert_allclose(np.linalg.norm(col(rows, "quat"), axis=1), 1.0, atol=1e-12)
    assert np.all(col(rows, "pos_mode") == 0) and np.all(col(rows, "att_mode") == 0)


def test_circle_matches_eq_54():
    """The paper's circle: p_d = [5 sin(pi/10 (t-5)), 5 cos(pi/10 (t-5)) - 5, -3]."""
    paper = tr.Circle(start_ned_m=(0.0, 0.0, -3.0), radius_m=5.0, period_s=20.0, start_s=5.0)
    t = np.linspace(5.0, 45.0, 401)
    expected = np.stack([5 * np.sin(np.pi / 10 * (t - 5)), 5 * np.cos(np.pi / 10 * (t - 5)) - 5, np.full_like(t, -3.0)], 1)
    np.testing.assert_allclose(col(tr.setpoints(paper, t), "pos_ned_m"), expected, atol=1e-12)


def test_circle_radius_speed_and_period():
    t = np.linspace(5.0, 45.0, 1001)
    rows = tr.setpoints(CIRCLE, t)
    centre = np.array(CIRCLE.start_ned_m) + [0.0, -CIRCLE.radius_m, 0.0]
    w = 2 * math.pi / CIRCLE.period_s
    np.testing.assert_allclose(np.linalg.norm(col(rows, "pos_ned_m") - centre, axis=1), 5.0, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(col(rows, "vel_ned_m_s"), axis=1), 5.0 * w, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(col(rows, "acc_ned_m_s2"), axis=1), 5.0 * w * w, atol=1e-12)
    np.testing.assert_allclose(col(rows, "pos_ned_m")[:, 2], -3.0)
    p = col(tr.setpoints(CIRCLE, [5.0, 15.0, 25.0, 45.0]), "pos_ned_m")
    np.testing.assert_allclose(p[[0, 2, 3]], [CIRCLE.start_ned_m] * 3, atol=1e-12)       # back after a period
    np.testing.assert_allclose(p[1], np.array(CIRCLE.start_ned_m) + [0, -10.0, 0], atol=1e-12)  # opposite side


def test_circle_holds_its_start_point_before_t0():
    rows = tr.setpoints(CIRCLE, np.linspace(0.0, 4.999, 50))
    np.testing.assert_array_equal(col(rows, "pos_ned_m"), np.tile(CIRCLE.start_ned_m, (50, 1)))
    assert not np.any(col(rows, "vel_ned_m_s")) and not np.any(col(rows, "acc_ned_m_s2"))


def test_step_holds_the_initial_pose_until_the_step_time():
    initial = tr.Pose((1.0, 2.0, -0.5), m3.quat_from_euler(0.0, 0.0, 1.0))
    target = tr.Step((0.0, 0.0, -3.0), (0.1, 0.2, 0.3), step_time_s=1.0)
    rows = tr.setpoints(target, [0.0, 0.999, 1.0, 5.0], initial)
    np.testing.assert_array_equal(col(rows, "pos_ned_m"), [initial.pos_ned_m] * 2 + [target.position_ned_m] * 2)
    np.testing.assert_allclose(col(rows, "quat"), [initial.quat] * 2 + [m3.quat_from_euler(0.1, 0.2, 0.3)] * 2)
    for name in ("vel_ned_m_s", "acc_ned_m_s2", "omega_frd_rad_s", "omega_dot_rad_s2"):
        assert not np.any(col(rows, name))


def test_sweep_follows_its_euler_angles_and_starts_smoothly():
    t = np.array([0.0, 4.99, 5.0, 6.0, 9.0, 20.0])
    rows = tr.setpoints(SWEEP, t)
    s = np.clip((t - 5.0) / 2.0, 0.0, 1.0)
    s = s ** 3 * (10 - 15 * s + 6 * s * s)
    w = 2 * np.pi / np.array(SWEEP.period_s)
    expected = np.array(SWEEP.attitude_rad) + np.array(SWEEP.amplitude_rad) * s[:, None] * np.sin(
        w * np.maximum(t - 5.0, 0.0)[:, None] + np.array(SWEEP.phase_rad))
    np.testing.assert_allclose(m3.euler_from_quat(col(rows, "quat")), expected, atol=1e-12)
    np.testing.assert_allclose(col(rows, "pos_ned_m"), np.tile(SWEEP.position_ned_m, (6, 1)))
    assert not np.any(col(rows, "vel_ned_m_s"))
    np.testing.assert_allclose(col(rows, "omega_frd_rad_s")[:3], 0.0, atol=1e-15)   # before and at the start
    np.testing.assert_allclose(col(rows, "omega_dot_rad_s2")[:3], 0.0, atol=1e-15)
    assert np.all(np.abs(col(rows, "omega_frd_rad_s")[3:]).max(axis=0) > 0.01)


def test_euler_quaternions_match_math3d():
    rng = np.random.default_rng(1)
    e = rng.uniform([-3, -1.5, -3], [3, 1.5, 3], size=(20, 3))
    np.testing.assert_allclose(tr.quat_from_euler(e), [m3.quat_from_euler(*x) for x in e], atol=1e-14)


def test_every_kind_is_registered():
    assert tr.KINDS == {"hold": tr.Hold, "step": tr.Step, "circle": tr.Circle, "attitude-sweep": tr.AttitudeSweep}
