"""Rigid-body physics against closed forms and conservation laws."""

import math

import numpy as np
import pytest

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.params import ROW
from tiltsitl.plant import dynamics

AF = airframe.load()
ZERO = (0.0, 0.0, 0.0)
NO_DIST = (ZERO, ZERO)


def free_flight(q, w, J, dt, n):
    p, v = ZERO, ZERO
    for _ in range(n):
        p, v, q, w = dynamics.rk4_step(p, v, q, w, ZERO, ZERO, NO_DIST, NO_DIST, NO_DIST, 1.0, J, 0.0, dt)
    return q, w


def test_constant_rate_rotation_closed_form():
    """Spin about a principal axis: q(t) = q0 o [cos(|w| t / 2), sin(|w| t / 2) w/|w|] (eq. 4)."""
    q0 = m3.quat_from_euler(0.3, -0.2, 1.0)
    w = (0.0, 0.0, 2.5)
    J = (0.02, 0.02, 0.04)
    T = 3.0
    q, w_end = free_flight(q0, w, J, 1e-3, 3000)
    half = 0.5 * 2.5 * T
    expected = m3.qmul(q0, (math.cos(half), 0.0, 0.0, math.sin(half)))
    np.testing.assert_allclose(q, expected, atol=1e-10)
    np.testing.assert_allclose(w_end, w, atol=1e-14)


def test_rotation_matrix_matches_eq3():
    q = m3.qnormalize((0.4, -0.3, 0.8, 0.2))
    v = (0.3, -1.2, 2.0)
    np.testing.assert_allclose(m3.rotate(q, v), m3.rotation_matrix(q) @ v, atol=1e-14)
    np.testing.assert_allclose(m3.rotate_inv(q, m3.rotate(q, v)), v, atol=1e-14)


@pytest.mark.parametrize("euler_deg, body, world", [
    ((0, 0, 90), (1, 0, 0), (0, 1, 0)),    # yaw 90: the nose points east
    ((90, 0, 0), (0, 1, 0), (0, 0, 1)),    # roll 90: the right wing points down
    ((0, 90, 0), (1, 0, 0), (0, 0, -1)),   # pitch 90: the nose points up
])
def test_rotation_of_axes_by_hand(euler_deg, body, world):
    """Body to world (FRD -> NED) for quarter turns, written out by hand."""
    q = m3.quat_from_euler(*np.radians(euler_deg))
    np.testing.assert_allclose(m3.rotate(q, tuple(map(float, body))), world, atol=1e-15)
    np.testing.assert_allclose(m3.rotation_matrix(q) @ body, world, atol=1e-15)


def test_torque_free_body_conserves_energy_and_world_momentum():
    """An asymmetric body tumbling freely: kinetic energy and R(q) J w are constant (checks the Coriolis term)."""
    J = (0.021, 0.035, 0.05)
    q, w = (1.0, 0.0, 0.0, 0.0), (3.0, 0.5, -2.0)
    def invariants(q, w):
        Jw = np.multiply(J, w)
        return 0.5 * np.dot(w, Jw), np.array(m3.rotate(q, tuple(Jw)))
    E0, H0 = invariants(q, w)
    q1, w1 = free_flight(q, w, J, 1e-3, 10000)
    E1, H1 = invariants(q1, w1)
    assert abs(E1 - E0) / E0 < 1e-8
    np.testing.assert_allclose(H1, H0, rtol=0, atol=1e-8 * np.linalg.norm(H0))
    assert np.linalg.norm(np.subtract(w1, w)) > 0.1  # it really tumbled (the body rate changed)


def test_gyroscopic_term_present():
    """With no moment applied, an asymmetric spinning body still accelerates: -w x J w (eq. 8)."""
    J = (0.021, 0.035, 0.05)
    w = np.array([3.0, 0.5, -2.0])
    wdot = dynamics.derivative(ZERO, (1.0, 0, 0, 0), tuple(w), ZERO, ZERO, ZERO, ZERO, 1.0, J, 0.0)[3]
    # Euler's equations written out: J_x w_x' = (J_y - J_z) w_y w_z, and cyclically
    Jx, Jy, Jz = J
    expected = [(Jy - Jz) * w[1] * w[2] / Jx, (Jz - Jx) * w[2] * w[0] / Jy, (Jx - Jy) * w[0] * w[1] / Jz]
    np.testing.assert_allclose(wdot, expected, rtol=1e-13)


def test_free_fall_closed_form():
    p, v, q, w = ZERO, ZERO, (1.0, 0.0, 0.0, 0.0), ZERO
    for _ in range(1000):
        p, v, q, w = dynamics.rk4_step(p, v, q, w, ZERO, ZERO, NO_DIST, NO_DIST, NO_DIST, 2.0, (1, 1, 1), 9.81, 1e-3)
    assert p[2] == pytest.approx(0.5 * 9.81, rel=1e-12)
    assert v[2] == pytest.approx(9.81, rel=1e-12)


def test_ground_holds_and_stops_a_falling_vehicle():
    """Disarmed, dropped from 2 m: it lands, never sinks below z = 0, and does not bounce."""
    f = core.Fleet.create(AF, {}, pos_ned_m=(0.0, 0.0, -2.0))
    f.row[0, ROW.armed] = 0.0
    log = f.advance(2.0, core.hold_setpoint(), log_hz=500.0)[0]
    z = log[:, OUT["pos_ned_m"]][:, 2]
    assert z.max() <= 0.0
    t_land = math.sqrt(2 * 2.0 / 9.81)
    after = log[:, OUT["time_s"]][:, 0] > t_land + 0.01
    np.testing.assert_allclose(z[after], 0.0)
    np.testing.assert_allclose(log[after][:, OUT["vel_ned_m_s"]], 0.0)
    assert np.all(log[after][:, OUT["on_ground"]] == 1.0)


def test_takes_off_from_the_ground_and_hovers_at_424():
    f = core.Fleet.create(AF, {})
    log = f.advance(10.0, core.hold_setpoint((0.0, 0.0, -3.0)), log_hz=50.0)[0]
    np.testing.assert_allclose(log[-1, OUT["pos_ned_m"]], [0, 0, -3], atol=1e-4)
    np.testing.assert_allclose(log[-1, OUT["motor_rad_s"]], AF.hover_motor_rad_s, rtol=1e-5)
    assert AF.hover_motor_rad_s == pytest.approx(424.29, abs=0.01)


def test_actuator_lag_is_first_order():
    """A motor with time constant tau reaches 1 - 1/e of a step after tau."""
    tau, n = 0.05, 0.0
    for _ in range(50):
        n = dynamics.first_order(n, 100.0, 1e-3, tau)
    assert n == pytest.approx(100.0 * (1 - math.exp(-1.0)), rel=1e-9)


def test_tilt_servo_lag_takes_the_short_way_across_180_degrees():
    """From 170 deg to -170 deg: the 20 deg error through 180 deg decays as exp(-t / tau); the angle
    never visits 0 (the long way round), and it stays in [-180, 180)."""
    tau, dt = 0.05, 1e-3
    a, start, goal = math.radians(170.0), math.radians(170.0), math.radians(-170.0)
    for k in range(1, 201):
        a = dynamics.first_order_angle(a, goal, dt, tau)
        assert -math.pi <= a < math.pi and abs(a) > math.radians(169.0)
        travelled = math.radians(20.0) * (1.0 - math.exp(-k * dt / tau))  # along +angle, through 180 deg
        assert dynamics.wrap_pi(start + travelled) == pytest.approx(a, abs=1e-12)
    assert dynamics.first_order_angle(start, goal, dt, 0.0) == goal  # ideal servo


@pytest.mark.parametrize("limit_deg", [180.0, 170.0])
def test_the_core_servo_wraps_only_without_end_stops(limit_deg):
    """Disarmed (tilt command 0) from a tilt of 270 deg: a continuous servo (limits +-180 deg) turns the
    short way, 270 = -90 -> 0; with end stops at +-170 deg it cannot pass 180 and unwinds 270 -> 0."""
    tau = 0.05
    f = core.Fleet.create(AF, {"SIM_SRV_TC": tau})
    f.row[0, ROW.tilt_min_rad], f.row[0, ROW.tilt_max_rad] = math.radians(-limit_deg), math.radians(limit_deg)
    f.row[0, ROW.armed] = 0.0
    f.x[0, STATE["tilt_rad"]] = math.radians(270.0)
    f.advance(0.2, core.hold_setpoint())
    start = -math.pi / 2 if limit_deg == 180.0 else 1.5 * math.pi
    np.testing.assert_allclose(f.x[0, STATE["tilt_rad"]], start * math.exp(-0.2 / tau), rtol=1e-9)


def test_servo_rate_limit_is_a_ramp_the_short_way_across_180_degrees():
    """An ideal servo limited to 100 deg/s from 170 deg to -170 deg: a ramp of 0.1 deg per ms through 180 deg
    (never through 0), in [-180, 180), reaching the goal after 0.2 s and holding it."""
    step = math.radians(100.0) * 1e-3
    a, start, goal = math.radians(170.0), math.radians(170.0), math.radians(-170.0)
    for k in range(1, 301):
        a = dynamics.rate_limited(a, dynamics.first_order_angle(a, goal, 1e-3, 0.0), step, True)
        assert -math.pi <= a < math.pi
        expected = dynamics.wrap_pi(start + min(k * step, math.radians(20.0)))
        assert abs(dynamics.wrap_pi(a - expected)) < 1e-12  # at 180 deg itself either end of the interval
    assert a == pytest.approx(goal, abs=1e-12)
    # with end stops the same limit unwinds the long way: 340 deg at 100 deg/s, 2 s later still 140 deg off
    a = start
    for _ in range(2000):
        a = dynamics.rate_limited(a, goal, step, False)
    assert a == pytest.approx(goal + math.radians(140.0), abs=1e-9)


@pytest.mark.parametrize("limit_deg", [180.0, 170.0])
def test_the_core_servo_rate_limit_on_top_of_the_lag(limit_deg):
    """Disarmed (tilt command 0) from 270 deg, SIM_SRV_TC 50 ms and SIM_SRV_RATE 90 deg/s: the lag alone
    would turn at |error| / tau (thousands of deg/s), so the servo ramps at exactly 90 deg/s: after 0.5 s
    the continuous servo is at -90 + 45 = -45 deg, the one with end stops at 270 - 45 = 225 deg."""
    f = core.Fleet.create(AF, {"SIM_SRV_TC": 0.05, "SIM_SRV_RATE": 90.0})
    f.row[0, ROW.tilt_min_rad], f.row[0, ROW.tilt_max_rad] = math.radians(-limit_deg), math.radians(limit_deg)
    f.row[0, ROW.armed] = 0.0
    f.x[0, STATE["tilt_rad"]] = math.radians(270.0)
    f.advance(0.5, core.hold_setpoint())
    expected = -45.0 if limit_deg == 180.0 else 225.0
    np.testing.assert_allclose(np.degrees(f.x[0, STATE["tilt_rad"]]), expected, atol=1e-9)


def test_the_core_motor_lag_is_the_closed_form_step_response():
    """Disarmed (motor command 0) from 400 rad/s with SIM_MOT_TC 50 ms: n(t) = 400 exp(-t / tau) at
    t = 0.2 s, through the compiled core's actuator stage."""
    f = core.Fleet.create(AF, {"SIM_MOT_TC": 0.05})
    f.row[0, ROW.armed] = 0.0
    f.x[0, STATE["motor_rad_s"]] = 400.0
    f.advance(0.2, core.hold_setpoint((0.0, 0.0, 0.0)))
    np.testing.assert_allclose(f.x[0, STATE["motor_rad_s"]], 400.0 * math.exp(-0.2 / 0.05), rtol=1e-9)


@pytest.mark.parametrize("kind", [1, 2, 3])
def test_rk4_disturbance_points_equal_direct_evaluation(kind):
    """The angle-addition shortcut of one RK4 step equals eqs. (55)-(56) evaluated at t, t + h/2, t + h."""
    from tiltsitl.plant import disturbance as dist

    row = core.parameter_row(AF, {"SIM_DIST_TYPE": kind, "SIM_GUST_AMP": 5.0, "SIM_DIST_FX": 1.0})
    h = 1e-3
    rot = dist.rk4_rotations(h)
    for t in (0.0, 1.234, 57.5, 1e4 + 0.3):
        got = dist.disturbance_rk4(dist.profile(row), t, h, rot)
        for d, tt in zip(got, (t, t + 0.5 * h, t + h)):
            F, M = dist.disturbance(row, tt)
            np.testing.assert_allclose(d[0], F, rtol=0, atol=1e-11)
            np.testing.assert_allclose(d[1], M, rtol=0, atol=1e-11)


def test_paper_disturbance_closed_form():
    """Eqs. (55)-(56) at t = pi / 2: F / m = [3, 2, 3], M = [0.3 sin(pi/4) + 0.6, 0.3 cos(pi/4) + 0.6, 0.9]."""
    from tiltsitl.plant import disturbance as dist

    F, M = dist.disturbance(core.parameter_row(AF, {"SIM_DIST_TYPE": 1}), math.pi / 2)
    np.testing.assert_allclose(np.array(F) / AF.mass_kg, [3.0, 2.0, 3.0], atol=1e-12)
    s = math.sqrt(0.5)
    np.testing.assert_allclose(M, [0.3 * s + 0.6, 0.3 * s + 0.6, 0.9], atol=1e-12)
