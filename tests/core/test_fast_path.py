"""The core's shortcuts against the plain evaluation they replace.

The compiled step takes the sine and cosine of each commanded tilt as N_l / T and N_v / T instead of
sin and cos of atan2(N_l, N_v), and with ideal actuators it takes atan2 only when a tilt is shown.
Here the identity is checked on its own, and a flight of the core is checked against a slow path: the
same step assembled in Python from the array functions that evaluate every angle and every sine
(allocate -> atan2, rotor_wrench -> sin, cos), one call per stage.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.allocation import linear
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import DIST_PAPER, ROW
from tiltsitl.control.inner import eso_step, pd_law
from tiltsitl.control.outer import attitude_loop, position_loop
from tiltsitl.plant import disturbance as dist
from tiltsitl.plant import dynamics

AF = airframe.load()
TOLERANCE = 1e-9
UNLIMITED = (AF.kf_n_s2, 0.0, 1e9, -math.pi, math.pi)


@pytest.mark.parametrize("seed", range(3))
def test_tilt_sine_and_cosine_without_trigonometry(seed):
    """sin(atan2(y, x)) = y / sqrt(x^2 + y^2), cos(atan2(y, x)) = x / sqrt(x^2 + y^2), in all four quadrants."""
    rng = np.random.default_rng(seed)
    pinv = rng.normal(size=(2, 6))
    for _ in range(500):
        w = rng.normal(0.0, 20.0, 6)
        n, a, s, c, clipped, (N_l, N_v) = linear.rotor_command(pinv[0], pinv[1], w, UNLIMITED, False, True)
        assert not clipped
        assert N_l == pytest.approx(pinv[0] @ w, abs=1e-12) and N_v == pytest.approx(pinv[1] @ w, abs=1e-12)
        assert a == math.atan2(N_l, N_v)
        assert abs(s - math.sin(a)) < 4e-16 and abs(c - math.cos(a)) < 4e-16
        assert n == pytest.approx(math.sqrt(math.hypot(N_l, N_v) / AF.kf_n_s2), rel=1e-15)


def test_a_clipped_or_failed_tilt_takes_the_sine_of_the_clipped_angle():
    pinv = np.zeros((2, 6))
    pinv[0, 0], pinv[1, 2] = 1.0, 1.0  # N_l = wrench x, N_v = wrench z
    w = np.array([1.0, 0.0, 1.0, 0.0, 0.0, 0.0])  # tilt 45 degrees
    limits = (AF.kf_n_s2, 0.0, 1e9, -0.5, 0.5)
    _, a, s, c, clipped, _ = linear.rotor_command(pinv[0], pinv[1], w, limits, False, True)
    assert clipped and a == 0.5 and (s, c) == (math.sin(0.5), math.cos(0.5))
    n, a, s, c, clipped, _ = linear.rotor_command(pinv[0], pinv[1], w, UNLIMITED, True, True)
    assert (n, a, s, c, clipped) == (0.0, 0.0, 0.0, 1.0, False)


def test_without_the_angle_the_speed_is_the_same_and_the_tilt_is_left_out():
    pinv = np.random.default_rng(4).normal(size=(2, 6))
    w = np.arange(6.0) - 2.0
    eager = linear.rotor_command(pinv[0], pinv[1], w, UNLIMITED, False, True)
    lazy = linear.rotor_command(pinv[0], pinv[1], w, UNLIMITED, False, False)
    assert lazy[0] == eager[0] and lazy[2:] == eager[2:] and math.isnan(lazy[1])
    assert math.atan2(*lazy[5]) == eager[1]


def test_rotor_wrench_from_ratios_equals_rotor_wrench_from_angles():
    rng = np.random.default_rng(7)
    row = core.parameter_row(AF)
    for _ in range(100):
        N = rng.normal(0.0, 10.0, (4, 2))
        tilt = np.arctan2(N[:, 0], N[:, 1])
        T = np.hypot(N[:, 0], N[:, 1])
        n = rng.uniform(0.0, 1000.0, 4)
        F, M = dynamics.rotor_wrench(row, n, tilt)
        F2, M2 = dynamics.rotor_wrench_trig(dynamics.rotor_geometry(row), n, N[:, 0] / T, N[:, 1] / T)
        np.testing.assert_allclose(np.r_[F2, M2], np.r_[F, M], rtol=0, atol=1e-12 * max(1.0, np.abs(np.r_[F, M]).max()))


def _slow_flight(row, pinv, x, sp, seconds):
    """Case c's step in Python, one stage at a time, every tilt from atan2 and every sine evaluated."""
    P = ROW
    dt = 1.0 / row[P.CTL_RATE_HZ]
    m, g, J = row[P.mass_kg], row[P.gravity_m_s2], tuple(row[ROW["inertia_kg_m2"]])
    m_true, J_true = m * row[P.SIM_MASS_SCALE], tuple(np.array(J) * row[P.SIM_J_SCALE])  # the simulated body
    def three(col):
        return tuple(row[col:col + 3])

    K, kvp, kvd, kwp, kwd = (three(col) for col in (P.POS_K_X, P.VEL_KP_X, P.VEL_KD_X, P.RATE_KP_X, P.RATE_KD_X))
    p, v, q, w = (tuple(x[STATE[name]]) for name in ("pos_ned_m", "vel_ned_m_s", "quat", "omega_frd_rad_s"))
    zf1, zf2, zm1, zm2 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    p_d, q_d = tuple(sp[0:3]), tuple(sp[9:13])
    zero = (0.0, 0.0, 0.0)
    n, a = np.zeros(4), np.zeros(4)
    prof, rot = dist.profile(row), dist.rk4_rotations(dt)
    for k in range(int(round(seconds / dt))):
        t = k * dt
        v_d, v_d_dot = position_loop(K, p_d, zero, zero, p, v, False)
        w_d, w_d_dot = attitude_loop(row[P.ATT_K_Q], q_d, zero, zero, q, w, False)
        F0, M0 = pd_law(kvp, kvd, m3.sub(v_d, v), v_d_dot), pd_law(kwp, kwd, m3.sub(w_d, w), w_d_dot)
        F_d = (m * (F0[0] - zf2[0]), m * (F0[1] - zf2[1]), m * (F0[2] - g - zf2[2]))
        M_d = (J[0] * (M0[0] - zm2[0]), J[1] * (M0[1] - zm2[1]), J[2] * (M0[2] - zm2[2]))
        wrench = np.r_[m3.rotate_inv(q, F_d), M_d]
        linear.allocate(pinv[0], wrench, row[P.kf_n_s2], row[P.motor_min_rad_s], row[P.motor_max_rad_s],
                        row[P.tilt_min_rad], row[P.tilt_max_rad], 0, n, a)
        F_b, M_b = dynamics.rotor_wrench(row, n, a)
        F_app = m3.rotate(q, F_b)
        zf1, zf2 = eso_step(zf1, zf2, v, (F_app[0] / m, F_app[1] / m, g + F_app[2] / m), row[P.ESO_F_B1],
                            row[P.ESO_F_B2], dt)
        zm1, zm2 = eso_step(zm1, zm2, w, (M_b[0] / J[0], M_b[1] / J[1], M_b[2] / J[2]), row[P.ESO_M_B1],
                            row[P.ESO_M_B2], dt)
        d0, dh, d1 = dist.disturbance_rk4(prof, t, dt, rot)
        p, v, q, w = dynamics.rk4_step(p, v, q, w, F_b, M_b, d0, dh, d1, m_true, J_true, g, dt)
        p, v, w, _ = dynamics.ground_contact(p, v, w)
    return np.array(p), np.array(q), a.copy()


@pytest.mark.parametrize("params", [{"SIM_DIST_TYPE": DIST_PAPER}, {"SIM_DIST_TYPE": DIST_PAPER, "SIM_J_SCALE": 1.5}])
def test_the_core_flies_as_the_slow_path_to_1e_9(params):
    """Case c's manoeuvre for 1.5 s (climb, roll 10, pitch 15, yaw 20 degrees under eqs. 55-56)."""
    sp = core.hold_setpoint((0.0, 0.0, -3.0), m3.quat_from_euler(*np.radians([10.0, 15.0, 20.0])))
    fleet = core.Fleet.create(AF, params)
    slow_p, slow_q, slow_tilt = _slow_flight(fleet.row[0], fleet.pinv, fleet.x[0], sp, 1.5)
    fleet.advance(1.5, sp)
    assert slow_p[2] < -1.0  # it flew: the comparison is between flights
    np.testing.assert_allclose(fleet.x[0, STATE["pos_ned_m"]], slow_p, rtol=0, atol=TOLERANCE)
    np.testing.assert_allclose(fleet.x[0, STATE["quat"]], slow_q, rtol=0, atol=TOLERANCE)
    # the state holds the last commanded tilts (taken lazily) and the output row the ones before them
    np.testing.assert_allclose(fleet.x[0, STATE["tilt_rad"]], slow_tilt, rtol=0, atol=TOLERANCE)
    assert np.all(np.isfinite(fleet.out[0, OUT["tilt_rad"]]))
