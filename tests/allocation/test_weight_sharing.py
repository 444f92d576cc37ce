"""The weight-sharing attitude of three rotors (allocation/weight_sharing.py), against facts found apart from it:
the rotors' exact wrench (eqs. 13-14) at the speeds and tilts its forces mean, a finite-difference look round the
optimum, and rotations checked by their action on vectors."""

import math

import numpy as np
import pytest

from tiltsitl.allocation import effectiveness
from tiltsitl.allocation import weight_sharing as ws
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3

AF = airframe.load()
WEIGHT = AF.mass_kg * AF.gravity_m_s2


def exact_wrench(failed, quat):
    """The wrench (body F, M) the three rotors make at the speeds and tilts of their share of the weight at
    ``quat``: forces from numpy's solve of the square map, then eqs. (13)-(14) from the tilts and speeds alone."""
    keep = ws.working(failed)
    F = np.array(m3.rotate_inv(quat, (0.0, 0.0, -WEIGHT)))
    N = np.zeros(8)
    N[keep] = np.linalg.solve(effectiveness.allocation_matrix(AF)[:, keep], np.concatenate([F, np.zeros(3)]))
    f = np.hypot(N[0::2], N[1::2])
    n, tilt = np.sqrt(f / AF.kf_n_s2), np.arctan2(N[0::2], N[1::2])
    return effectiveness.exact_effectiveness(AF, tilt) @ n ** 2, f


@pytest.mark.parametrize("failed", [1, 2, 3, 4])
def test_at_the_sharing_attitude_three_rotors_carry_the_weight_equally_with_no_moment(failed):
    roll, pitch = ws.sharing_tilt(AF, failed)
    q = m3.quat_from_euler(roll, pitch, 0.7)   # the heading plays no part
    wrench, f = exact_wrench(failed, q)
    np.testing.assert_allclose(m3.rotate(q, tuple(wrench[:3])), (0.0, 0.0, -WEIGHT), atol=1e-9)   # m g, up
    np.testing.assert_allclose(wrench[3:], 0.0, atol=1e-9)
    assert f[failed - 1] == 0.0
    others = np.delete(f, failed - 1)
    assert others.max() - others.min() < 1e-6 and others.min() == pytest.approx(8.465, abs=1e-3)
    assert others.max() < AF.kf_n_s2 * AF.motor_max_rad_s ** 2      # within the motor limit
    assert math.degrees(abs(roll)) == pytest.approx(13.953, abs=1e-3)
    assert math.degrees(abs(pitch)) == pytest.approx(13.557, abs=1e-3)


def test_level_leaves_the_opposite_rotor_idle_and_the_sharing_attitude_is_a_local_best_of_the_weakest_rotor():
    """Finite differences: every small tilt away from the equal share unloads one of the three rotors."""
    inv = ws.inverse_map(AF, 1)
    assert ws.rotor_thrusts(inv, WEIGHT * ws.UP_FRD).min() < 1e-9            # level: rotor 3 carries nothing
    x0 = np.array(ws.sharing_tilt(AF, 1))
    best = ws.rotor_thrusts(inv, WEIGHT * ws.direction_of(*x0)).min()
    h = math.radians(0.01)
    for a in np.linspace(0.0, 2.0 * math.pi, 16, endpoint=False):
        x = x0 + h * np.array([math.cos(a), math.sin(a)])
        assert ws.rotor_thrusts(inv, WEIGHT * ws.direction_of(*x)).min() < best


def test_a_disturbance_moment_moves_the_equal_share_and_it_still_balances():
    inv = ws.inverse_map(AF, 1)
    moment = np.array([0.6, 0.9, 0.6])                               # case c's order of magnitude (eq. 56)
    x = ws.equal_share(inv, WEIGHT, moment, ws.sharing_tilt(AF, 1))
    assert x is not None and np.hypot(*np.subtract(x, ws.sharing_tilt(AF, 1))) > math.radians(1.0)
    f = ws.rotor_thrusts(inv, WEIGHT * ws.direction_of(*x), moment)
    assert f.max() - f.min() < 1e-6


def test_the_sharing_attitude_points_the_direction_along_the_force_and_keeps_the_heading():
    d = ws.sharing_direction(AF, 1)
    for force in [(0.0, 0.0, -WEIGHT), (4.0, -3.0, -25.0)]:
        q = ws.sharing_attitude(d, force, 0.4)
        np.testing.assert_allclose(m3.rotation_matrix(q) @ d, np.array(force) / np.linalg.norm(force), atol=1e-12)
    roll, pitch, yaw = m3.euler_from_quat(ws.sharing_attitude(d, (0.0, 0.0, -WEIGHT), 0.4))
    np.testing.assert_allclose((roll, pitch, yaw), (*ws.sharing_tilt(AF, 1), 0.4), atol=1e-12)


def test_quat_of_inverts_rotation_matrix_and_least_rotation_takes_a_onto_b():
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.normal(size=4)
        q = q / np.linalg.norm(q) * np.sign(q[0])
        np.testing.assert_allclose(ws.quat_of(m3.rotation_matrix(q)), q, atol=1e-12)
        a, b = (v / np.linalg.norm(v) for v in rng.normal(size=(2, 3)))
        R = ws.least_rotation(a, b)
        np.testing.assert_allclose(R @ a, b, atol=1e-12)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)) == pytest.approx(math.acos(np.clip(a @ b, -1, 1)))
    np.testing.assert_allclose(ws.least_rotation(ws.UP_NED, -ws.UP_NED) @ ws.UP_NED, -ws.UP_NED, atol=1e-12)


def test_a_rotor_that_is_not_there_is_refused():
    with pytest.raises(ValueError, match="failed rotor must be 1..4, got 5"):
        ws.working(5)
