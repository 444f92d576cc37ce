"""The attainable wrench set against independent facts: the hover weight, the closed-form largest lift of
four vertical rotors, the constrained allocator's own answers (what it cannot reproduce is outside, what it
reproduces is inside), and the pseudo-inverse's sufficient test."""

import dataclasses
import math

import numpy as np
import pytest

from tiltsitl.allocation import attainable, constrained, effectiveness
from tiltsitl.base import airframe
from tiltsitl.base.math3d import quat_from_euler

AF = airframe.load()
AF600 = dataclasses.replace(AF, motor_max_rad_s=600.0)
A = effectiveness.allocation_matrix(AF)
TABLES = constrained.allocation_tables(AF)
W_F, W_M = 1.0, 100.0
EPS = constrained.EPS_REL * min(W_F, W_M) ** 2
LEVEL = (1.0, 0.0, 0.0, 0.0)
SETS600 = attainable.rotor_sets(AF600, vertices=100)   # polygons within 5e-4 of the discs


def weight_n(af):
    return af.mass_kg * af.gravity_m_s2


def test_hover_fits_at_the_nominal_weight_and_the_largest_lift_is_four_vertical_rotors():
    sets = attainable.rotor_sets(AF)
    hover = attainable.fit(sets, [0.0, 0.0, -weight_n(AF)], [0.0, 0.0, 0.0])
    lift = 4.0 * AF.kf_n_s2 * AF.motor_max_rad_s ** 2     # every rotor at zero tilt, full speed: 209.4 N
    assert hover.fits and not hover.outside
    assert hover.scale_inner == pytest.approx(lift / weight_n(AF), rel=1e-9)
    assert hover.scale_outer == pytest.approx(lift / weight_n(AF), rel=1e-9)
    up = attainable.fit(sets, [0.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    assert up.scale_inner == pytest.approx(lift, rel=1e-9)
    # tilted by roll 30 deg the same world lift needs a lateral body force too: less than the level lift
    tilted = attainable.fit(sets, [0.0, 0.0, -1.0], [0.0, 0.0, 0.0], quat_from_euler(math.radians(30), 0.0, 0.0))
    assert tilted.scale_outer < up.scale_inner
    # below the hover speed of four rotors (424 rad/s) the weight is out of reach
    weak = attainable.rotor_sets(dataclasses.replace(AF, motor_max_rad_s=0.99 * AF.hover_motor_rad_s))
    assert attainable.fit(weak, [0.0, 0.0, -weight_n(AF)], [0.0, 0.0, 0.0]).outside


def solve(wrench_frd, f_max):
    N, mu = np.empty(8), np.empty(4)
    it = constrained.solve(TABLES[0], np.asarray(wrench_frd, float), f_max, 0, W_F, W_M, EPS, N, mu)
    return N, it


def random_wrenches(seed, n):
    """Body wrenches around hover at 600 rad/s, from well inside to well outside the set."""
    rng = np.random.default_rng(seed)
    F = rng.normal(0.0, 12.0, (n, 3)) + [0.0, 0.0, -weight_n(AF)]
    return np.hstack([F, rng.normal(0.0, 1.5, (n, 3))])


def test_inside_iff_the_constrained_allocation_reproduces_the_wrench():
    """A wrench is attainable exactly when some N within the discs makes it; the constrained allocation
    (constrained.py: its own dual Newton solver, no linear program) then finds one that makes it (up to its
    minimum-norm tie-break eps), and otherwise leaves a residual. Points within the polygons' gap of the
    boundary are left out."""
    f_max = AF600.kf_n_s2 * 600.0 ** 2
    inside = outside = 0
    for w in random_wrenches(7, 60):
        N, _ = solve(w, f_max)
        residual = np.linalg.norm(A @ N - w) / np.linalg.norm(w)
        f = attainable.fit(SETS600, w[:3], w[3:])   # level: the world force is the body force
        if abs(f.scale_inner - 1.0) < 0.01:
            continue
        if f.fits:
            inside += 1
            assert residual < 1e-3, (w, f, residual)
        else:
            assert f.outside
            outside += 1
            assert residual > 1e-3, (w, f, residual)
    assert inside >= 10 and outside >= 10


def test_a_wrench_the_solver_cannot_make_is_outside_and_falls_short_as_it_does():
    """Case c's first wanted wrench at 600 rad/s (82.9 N, mostly up): the solver scales onto the discs
    and misses it; the set says it is outside, and by how much."""
    f_max = AF600.kf_n_s2 * 600.0 ** 2
    w = np.array([-3.0, -2.0, -82.0, 0.05, 0.1, 0.05])
    N, it = solve(w, f_max)
    assert it != 0 and np.linalg.norm(A @ N - w) > 1.0
    f = attainable.fit(SETS600, w[:3], w[3:])
    assert f.outside and f.scale_outer < 0.6
    # no rotor lifts more than f_max: a scale of w with more than 4 f_max up is out of reach
    assert f.scale_outer <= 4 * f_max / 82.0
    # what the solver does make is attainable (up to its scaling onto the discs' polygons)
    made = A @ N
    assert attainable.fit(SETS600, made[:3], made[3:]).scale_outer >= 1.0
    assert f.shortfall_force_n == pytest.approx((1 - f.scale_inner) * np.linalg.norm(w[:3]), rel=1e-12)


def test_the_pseudo_inverse_test_is_sufficient():
    ws = random_wrenches(3, 40)
    ok = attainable.pseudo_inverse_fits(AF600, ws)
    assert ok.any() and not ok.all()
    for w in ws[ok]:
        assert attainable.fit(SETS600, w[:3], w[3:]).fits


def test_a_failed_rotor_makes_nothing():
    sets = attainable.rotor_sets(AF, failed=2)
    assert sets.working == (True, False, True, True)
    # three rotors lift at most 3 f_max (with the moment free they could; held at zero they lift less)
    up = attainable.fit(sets, [0.0, 0.0, -1.0], [0.0, 0.0, 0.0])
    assert up.scale_outer < 3.0 * AF.kf_n_s2 * AF.motor_max_rad_s ** 2 * (1 + 1e-9)
    assert attainable.fit(sets, [0.0, 0.0, -weight_n(AF)], [0.0, 0.0, 0.0]).fits


def test_a_narrow_tilt_range_makes_no_side_force():
    """Tilts within +-0.5 deg: the largest north force with the weight carried is at most the lateral
    components sin(0.5 deg) f_max of the four rotors."""
    af = dataclasses.replace(AF, tilt_min_rad=math.radians(-0.5), tilt_max_rad=math.radians(0.5))
    sets = attainable.rotor_sets(af)
    f_max = af.kf_n_s2 * af.motor_max_rad_s ** 2
    hover = [0.0, 0.0, -weight_n(af)]
    assert attainable.fit(sets, hover, [0.0, 0.0, 0.0]).fits
    # with no lift there is no side force either (every rotor points within 0.5 deg of up)
    assert attainable.fit(sets, [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]).scale_outer == pytest.approx(0.0, abs=1e-9)
    inner, outer = attainable.force_slice(sets, LEVEL, np.zeros(3), hover, (0, 2), 4)   # ray 0: north
    assert 0.0 < inner[0, 0] <= outer[0, 0] <= 4 * math.sin(math.radians(0.5)) * f_max * (1 + 1e-9)


def test_the_force_slice_reaches_the_largest_lift_straight_up():
    inner, outer = attainable.force_slice(SETS600, LEVEL, np.zeros(3), [0.0, 0.0, -weight_n(AF)], (0, 2), 8)
    lift = 4.0 * AF600.kf_n_s2 * 600.0 ** 2
    up = np.argmin(inner[:, 2])     # the ray at -90 deg in the north-down plane points up
    assert inner[up, 2] == pytest.approx(-lift, rel=1e-9) and outer[up, 2] == pytest.approx(-lift, rel=1e-9)
    assert np.all(np.linalg.norm(outer - [0, 0, -weight_n(AF)], axis=1)
                  >= np.linalg.norm(inner - [0, 0, -weight_n(AF)], axis=1) - 1e-9)
    with pytest.raises(ValueError, match="not attainable"):
        attainable.force_slice(SETS600, LEVEL, np.zeros(3), [0.0, 0.0, -1.1 * lift], (0, 2), 4)
