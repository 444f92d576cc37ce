"""The rotor geometry against matrices written out by hand (eqs. 13-14, 33 as docs/paper-corrections.md corrects them)."""

import math

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.allocation import effectiveness
from tiltsitl.allocation import linear as allocation
from tiltsitl.base import airframe
from tiltsitl.plant import dynamics

AF = airframe.load()
S2 = math.sqrt(2.0) / 2.0
L, CD, KF = AF.arm_m, AF.cd_m, AF.kf_n_s2

# Eq. (33) as printed, with row 5 (M_y), column 6 (N_v3) corrected from +sqrt(2)/2 l to -sqrt(2)/2 l.
A33 = np.array([
    [-S2, 0, -S2, 0, S2, 0, S2, 0],
    [S2, 0, -S2, 0, -S2, 0, S2, 0],
    [0, -1, 0, -1, 0, -1, 0, -1],
    [S2 * CD, -S2 * L, -S2 * CD, -S2 * L, -S2 * CD, S2 * L, S2 * CD, S2 * L],
    [-S2 * CD, S2 * L, -S2 * CD, -S2 * L, S2 * CD, -S2 * L, S2 * CD, S2 * L],
    [L, CD, L, -CD, L, CD, L, -CD],
])


def a14(alpha):
    """Eq. (14) written out column by column, with the lost M_y entries of columns 3 and 4 restored."""
    s, c = np.sin(alpha), np.cos(alpha)
    return KF * np.array([
        [-S2 * s[0], -S2 * s[1], S2 * s[2], S2 * s[3]],
        [S2 * s[0], -S2 * s[1], -S2 * s[2], S2 * s[3]],
        [-c[0], -c[1], -c[2], -c[3]],
        [S2 * (CD * s[0] - L * c[0]), -S2 * (L * c[1] + CD * s[1]), -S2 * (CD * s[2] - L * c[2]), S2 * (L * c[3] + CD * s[3])],
        [S2 * (L * c[0] - CD * s[0]), -S2 * (L * c[1] + CD * s[1]), S2 * (CD * s[2] - L * c[2]), S2 * (L * c[3] + CD * s[3])],
        [L * s[0] + CD * c[0], L * s[1] - CD * c[1], L * s[2] + CD * c[2], L * s[3] - CD * c[3]],
    ])


def test_allocation_matrix_equals_eq33_corrected():
    np.testing.assert_allclose(effectiveness.allocation_matrix(AF), A33, atol=1e-15)


def test_printed_eq33_entry_is_a_misprint():
    """As printed, (33) row 5 column 6 makes equal hover thrusts pitch the vehicle by 2.56 N m."""
    printed = A33.copy()
    printed[4, 5] = +S2 * L
    hover = np.tile([0.0, AF.mass_kg * AF.gravity_m_s2 / 4], 4)
    assert abs((printed @ hover)[4]) == pytest.approx(2.56, abs=0.01)
    assert abs((A33 @ hover)[4]) < 1e-12


@pytest.mark.parametrize("seed", range(5))
def test_exact_effectiveness_equals_eq14(seed):
    alpha = np.random.default_rng(seed).uniform(-math.pi, math.pi, 4)
    np.testing.assert_allclose(effectiveness.exact_effectiveness(AF, alpha), a14(alpha), atol=1e-15)


@pytest.mark.parametrize("seed", range(5))
def test_plant_wrench_equals_linear_map(seed):
    """The compiled plant's rotor wrench (rotor frames, eqs. 6, 10, 11) = A N (eq. 32) = A(alpha) n^2 (eq. 13)."""
    rng = np.random.default_rng(seed)
    n, alpha = rng.uniform(100, 1000, 4), rng.uniform(-math.pi, math.pi, 4)
    row = core.parameter_row(AF)
    F, M = dynamics.rotor_wrench(row, n, alpha)
    w = np.concatenate([F, M])
    np.testing.assert_allclose(w, A33 @ effectiveness.rotor_forces(AF, n, alpha), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(w, effectiveness.exact_effectiveness(AF, alpha) @ n**2, rtol=1e-12, atol=1e-12)


def test_allocation_round_trip():
    """A(alpha) n^2 returns the commanded wrench to 1e-9 wherever no actuator saturates (eqs. 35-37)."""
    rng = np.random.default_rng(1)
    pinv = allocation.pseudo_inverses(AF)
    row = core.parameter_row(AF)
    worst, checked = 0.0, 0
    for _ in range(2000):
        w = np.concatenate([rng.normal(0, 15, 3) + [0, 0, -22.3], rng.normal(0, 2, 3)])
        n, a = np.zeros(4), np.zeros(4)
        sat = allocation.allocate(pinv[0], w, KF, AF.motor_min_rad_s, AF.motor_max_rad_s,
                                  AF.tilt_min_rad, AF.tilt_max_rad, 0, n, a)
        if sat:
            continue
        F, M = dynamics.rotor_wrench(row, n, a)
        worst = max(worst, np.linalg.norm(np.concatenate([F, M]) - w) / np.linalg.norm(w))
        checked += 1
    assert checked > 1500
    assert worst < 1e-9


def test_saturation_is_reported():
    pinv = allocation.pseudo_inverses(AF)
    n, a = np.zeros(4), np.zeros(4)
    w = np.array([0, 0, -400.0, 0, 0, 0])  # 18 times the weight
    assert allocation.allocate(pinv[0], w, KF, 0.0, AF.motor_max_rad_s, AF.tilt_min_rad, AF.tilt_max_rad, 0, n, a)
    np.testing.assert_allclose(n, AF.motor_max_rad_s)


def test_hover_speed_closed_form():
    """Eq. (36) corrected: equal vertical thrusts m g / 4 need n = sqrt(m g / (4 k_f)) = 424 rad/s."""
    pinv = allocation.pseudo_inverses(AF)
    n, a = np.zeros(4), np.zeros(4)
    w = np.array([0, 0, -AF.mass_kg * AF.gravity_m_s2, 0, 0, 0])
    allocation.allocate(pinv[0], w, KF, 0.0, 1e4, -math.pi, math.pi, 0, n, a)
    np.testing.assert_allclose(n, math.sqrt(2.274 * 9.81 / (4 * 3.098e-5)), rtol=1e-12)
    assert n[0] == pytest.approx(424.29, abs=0.01)
    np.testing.assert_allclose(a, 0.0, atol=1e-12)


def test_failed_motor_allocation_keeps_the_rotor_off():
    pinv = allocation.pseudo_inverses(AF)
    A = effectiveness.allocation_matrix(AF)
    w = np.array([0, 0, -22.3, 0.1, 0, 0])
    N = pinv[2] @ w
    assert np.all(N[2:4] == 0.0)
    np.testing.assert_allclose(A @ N, w, atol=1e-9)  # three tilting rotors still span the wrench
