"""The attitude error 2 atan2(|q_v,e|, |q_0,e|) against rotations whose angle is known exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltsitl.base import math3d


def axis_angle(axis, angle_rad) -> np.ndarray:
    """The unit quaternion of a rotation by angle_rad about axis, written out (not from math3d)."""
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return np.concatenate([[math.cos(angle_rad / 2)], math.sin(angle_rad / 2) * axis])


def hamilton(a, b) -> np.ndarray:
    """a o b written out component by component."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


@pytest.mark.parametrize("angle_rad", [1e-9, 1.2e-4, math.radians(0.007), 0.3, 2.5, math.pi - 1e-6])
def test_small_and_large_rotations_exact(angle_rad):
    q = axis_angle([0.3, -1.0, 0.4], 0.9)              # an arbitrary attitude
    q_d = hamilton(q, axis_angle([1.0, 2.0, -0.5], angle_rad))   # q_d = q o r: q^-1 o q_d = r
    assert math3d.attitude_error_rad(q, q_d) == pytest.approx(angle_rad, rel=1e-12, abs=1e-15)


def test_acos_would_lose_a_small_angle():
    # the reason for atan2: 2 acos(w) of a 1e-9 rad rotation in float64 is off by far more than 1e-12
    r = axis_angle([0.0, 0.0, 1.0], 1e-9)
    assert abs(2 * math.acos(r[0]) - 1e-9) > 1e-12
    assert math3d.attitude_error_rad([1.0, 0.0, 0.0, 0.0], r) == pytest.approx(1e-9, rel=1e-12)


def test_sign_and_scale_of_the_quaternions_do_not_matter():
    q, r = axis_angle([1.0, 1.0, 0.0], 0.4), axis_angle([0.0, 1.0, 1.0], 0.25)
    q_d = hamilton(q, r)
    for a, b in ((-q, q_d), (q, -q_d), (2.0 * q, 0.5 * q_d)):
        assert math3d.attitude_error_rad(a, b) == pytest.approx(0.25, rel=1e-12)


def test_arrays_and_nan():
    angles = np.array([0.0, 1e-6, 0.5, math.pi])
    q_d = np.array([axis_angle([0.0, 1.0, 0.0], a) for a in angles])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (len(angles), 1))
    np.testing.assert_allclose(math3d.attitude_error_rad(q, q_d), angles, rtol=1e-12, atol=0)
    q_d[1] = np.nan
    assert np.isnan(math3d.attitude_error_rad(q, q_d)[1])
