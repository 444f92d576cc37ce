"""The jerk-limited legs of the navigator against closed forms and finite differences."""

import math

import numpy as np
import pytest
from sitl_support import polyline_distance

from tiltsitl.sitl.flight import path
from tiltsitl.sitl.flight.path import Leg, Profile

V, A, J = 2.0, 1.5, 4.0


def sampled(p, n=20001):
    t = np.linspace(0.0, p.duration_s, n)
    s = np.array([p.sample(x) for x in t])
    return t, s


@pytest.mark.parametrize("distance", [0.01, 0.5, 3.0, 50.0])
def test_the_profile_ends_at_rest_on_the_distance_within_every_limit_and_is_its_own_derivative(distance):
    p = Profile.plan(distance, V, A, J)
    t, s = sampled(p)
    dt = t[1] - t[0]
    assert s[-1].tolist() == [distance, 0.0, 0.0] and s[0].tolist() == [0.0, 0.0, 0.0]
    assert s[:, 1].max() <= V + 1e-12 and np.abs(s[:, 2]).max() <= A + 1e-12
    assert np.abs(np.diff(s[:, 2]) / dt).max() <= J * (1 + 1e-9)          # jerk: finite difference of a
    assert np.abs(np.gradient(s[:, 0], dt) - s[:, 1]).max() < 1e-5        # v = ds/dt
    assert np.abs(np.gradient(s[:, 1], dt)[1:-1] - s[1:-1, 2]).max() < 5e-3  # a = dv/dt (kinks at the phase ends)
    assert np.all(np.diff(s[:, 0]) >= 0.0)                                # never backwards


def test_a_long_move_takes_the_closed_form_time_and_cruises_at_the_speed():
    """Both limits reached: T = D/v + v/a + a/j."""
    p = Profile.plan(50.0, V, A, J)
    assert p.duration_s == pytest.approx(50.0 / V + V / A + A / J, rel=1e-12)
    assert p.sample(p.duration_s / 2)[1] == pytest.approx(V)


def test_a_short_move_peaks_in_the_middle_symmetrically():
    p = Profile.plan(0.5, V, A, J)
    T = p.duration_s
    for x in np.linspace(0.0, T, 37):
        s1, v1, a1 = p.sample(x)
        s2, v2, a2 = p.sample(T - x)
        assert s1 + s2 == pytest.approx(0.5) and v1 == pytest.approx(v2) and a1 == pytest.approx(-a2, abs=1e-12)


def test_a_leg_keeps_its_horizontal_and_vertical_speeds_within_their_limits():
    up = Leg.between((0, 0, 0), (0, 0, -20), 0.0, 2.0, 1.5, 1.0, A, J)
    assert max(abs(up.sample(t)[1][2]) for t in np.linspace(0, up.profile.duration_s, 500)) == pytest.approx(1.5)
    diag = Leg.between((0, 0, 0), (30, 0, -30), 5.0, 2.0, 1.0, 1.0, A, J)   # vertical limit is the stricter
    vel = [diag.sample(t)[1] for t in np.linspace(5.0, 5.0 + diag.profile.duration_s, 2000)]
    assert max(-v[2] for v in vel) == pytest.approx(1.0, rel=1e-3) and max(v[0] for v in vel) <= 1.0 + 1e-9
    pos, v, a = diag.sample(5.0 + diag.profile.duration_s)
    assert pos == pytest.approx((30, 0, -30)) and v == (0.0, 0.0, 0.0)
    assert diag.sample(4.0)[0] == pytest.approx((0, 0, 0))   # before it leaves
    assert math.isclose(Leg.between((1, 2, 3), (1, 2, 3), 0.0, 2, 1, 1, A, J).sample(9.0)[0][0], 1.0)


# --- pass-through waypoints (path.Blend, blend_overlap, cornering_speed) ---------------------------------

D_ACC, TRAJ_P = 0.5, 0.5   # NAV_ACC_RAD, MPC_XY_TRAJ_P (their defaults)


def blended(points, v=V, a=A, j=J, accept=D_ACC):
    """The reference through ``points`` (each inner one passed through) sampled every millisecond:
    (t, pos, vel, acc), the legs planned and switched as the navigator does (at the overlap's start)."""
    turns = [None] + [path.turn_angle(points[i - 1], points[i], points[i + 1]) for i in range(1, len(points) - 1)] \
        + [None]
    scales = [1.0 if t is None else path.limit_scale(t) for t in turns]
    t0, legs = 0.0, []
    for i in range(len(points) - 1):
        k = max(scales[i], scales[i + 1])
        legs.append(Leg.between(points[i], points[i + 1], t0, v, v, v, a / k, j / k))
        if i + 2 < len(points):
            k2 = max(scales[i + 1], scales[i + 2] if i + 2 < len(points) else 1.0)
            nxt = Leg.between(points[i + 1], points[i + 2], 0.0, v, v, v, a / k2, j / k2)
            speed = path.cornering_speed(turns[i + 1], accept, a, TRAJ_P, v)
            t0 = legs[-1].t0_s + legs[-1].profile.duration_s - path.blend_overlap(
                legs[-1].profile, nxt.profile, turns[i + 1], speed, accept)
    rows, dt = [], 1e-3
    end = legs[-1].t0_s + legs[-1].profile.duration_s
    for t in np.arange(0.0, end + dt, dt):
        i = max(n for n, leg in enumerate(legs) if leg.t0_s <= t or n == 0)
        pos, vel, acc = path.Blend(legs[i], legs[i - 1] if i > 0 else None).sample(t)
        rows.append((t, pos, vel, acc))
    t = np.array([r[0] for r in rows])
    return t, np.array([r[1] for r in rows]), np.array([r[2] for r in rows]), np.array([r[3] for r in rows])


def check_smooth(t, pos, vel, acc, a=A, j=J):
    """v = dp/dt, a = dv/dt by finite differences; |a| <= A, |jerk| <= J (finite difference of a)."""
    dt = t[1] - t[0]
    assert np.abs(np.gradient(pos, dt, axis=0) - vel).max() < 1e-3
    assert np.abs(np.diff(vel, axis=0)).max() < a * dt * 1.01          # no velocity step anywhere
    assert np.linalg.norm(acc, axis=1).max() <= a * (1 + 1e-6)
    assert np.linalg.norm(np.diff(acc, axis=0), axis=1).max() / dt <= j * (1 + 1e-6)


def test_collinear_waypoints_are_flown_through_at_cruise_speed_without_a_drop():
    pts = [(0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (20.0, 0.0, -2.0), (30.0, 0.0, -2.0)]
    t, pos, vel, acc = blended(pts)
    speed = np.linalg.norm(vel, axis=1)
    between = (pos[:, 0] > 5.0) & (pos[:, 0] < 25.0)
    assert speed[between].min() == pytest.approx(V, rel=1e-6)       # never slower at x = 10 or 20
    assert speed.max() <= V * (1 + 1e-9)
    assert pos[-1] == pytest.approx(pts[-1]) and np.abs(pos[:, 1:] - [0.0, -2.0]).max() < 1e-12
    assert t[-1] == pytest.approx(30.0 / V + V / A + A / J, abs=2e-3)   # one rest-to-rest move's closed form
    check_smooth(t, pos, vel, acc)


@pytest.mark.parametrize("accept, binds", [(2.0, "speed"), (D_ACC, "radius")])
def test_a_90_degree_corner_is_passed_at_px4s_cornering_speed_within_the_acceptance_radius(accept, binds):
    """The speed in the middle of the corner is PX4's sqrt(MPC_XY_TRAJ_P MPC_ACC_HOR NAV_ACC_RAD tan 45 deg)
    unless the acceptance radius binds first (the default 0.5 m: then slower, never faster)."""
    pts = [(0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (10.0, 10.0, -2.0)]
    expected = math.sqrt(TRAJ_P * A * accept * math.tan(math.pi / 4))   # computeMaxSpeedInWaypoint, alpha = 90 deg
    assert path.cornering_speed(math.pi / 2, accept, A, TRAJ_P, V) == pytest.approx(expected)
    t, pos, vel, acc = blended(pts, accept=accept)
    speed = np.linalg.norm(vel, axis=1)
    # the middle of the blend: by symmetry where the path crosses the corner's bisector (x - 10 = -y)
    mid = np.argmin(np.abs((pos[:, 0] - 10.0) + pos[:, 1]) + 100.0 * (pos[:, 1] < 1e-9) + 100.0 * (pos[:, 0] > 10.0))
    if binds == "speed":
        assert speed[mid] == pytest.approx(expected, rel=2e-3)
    else:
        assert 0.8 * expected < speed[mid] < expected
    cut = max(polyline_distance(p, pts) for p in pos[::10])
    assert cut <= accept
    print(f"90 deg corner, NAV_ACC_RAD {accept:g} m: PX4 speed {expected:.3f} m/s, flown {speed[mid]:.3f} m/s, "
          f"cut {cut:.3f} m")
    check_smooth(t, pos, vel, acc)


def test_a_reversal_stops_at_the_waypoint():
    pts = [(0.0, 0.0, -2.0), (10.0, 0.0, -2.0), (0.0, 0.0, -2.0)]
    assert path.cornering_speed(math.pi, D_ACC, A, TRAJ_P, V) == 0.0
    t, pos, vel, acc = blended(pts)
    turn = np.argmax(pos[:, 0])
    assert pos[turn, 0] == pytest.approx(10.0) and np.linalg.norm(vel[turn]) < 1e-6
    check_smooth(t, pos, vel, acc)


@pytest.mark.parametrize("turn_deg", [20.0, 60.0, 120.0, 160.0])
def test_any_corner_keeps_within_the_limits_and_the_acceptance_radius(turn_deg):
    th = math.radians(turn_deg)
    pts = [(0.0, 0.0, -2.0), (6.0, 0.0, -2.0), (6.0 + 6.0 * math.cos(th), 6.0 * math.sin(th), -2.0)]
    t, pos, vel, acc = blended(pts)
    assert max(polyline_distance(p, pts) for p in pos[::10]) <= D_ACC
    assert np.linalg.norm(vel, axis=1).max() <= V * (1 + 1e-9)
    check_smooth(t, pos, vel, acc)
