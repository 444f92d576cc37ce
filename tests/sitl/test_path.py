"""The jerk-limited legs of the navigator against closed forms and finite differences."""

import math

import numpy as np
import pytest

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
