"""Straight legs between two places, timed by a jerk-limited speed profile (PX4's MPC_JERK_AUTO,
MPC_ACC_HOR, MPC_XY_CRUISE play these roles in its trajectory generator).

Along the leg's distance ``D`` the path parameter s(t) rises from 0 to D with the speed limited to
``v``, the acceleration to ``a`` and the jerk to ``j``: a seven-phase S-curve (jerk +j, 0, -j,
cruise, -j, 0, +j), with the cruise or the constant-acceleration phases shortened to nothing on short
legs (the peak speed and acceleration found in closed form). The leg gives position, velocity and
acceleration at any time, so the loop gets its feed-forward and never a step.

Pure functions of time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Profile:
    """s(t) of an S-curve rest-to-rest move over ``distance_m``: jerk phases of ``tj`` s, constant
    acceleration ``ta`` s, cruise ``tv`` s, at peak acceleration ``acc`` and jerk ``jerk``."""

    distance_m: float
    jerk: float
    acc: float
    tj: float
    ta: float
    tv: float

    @classmethod
    def plan(cls, distance_m: float, speed: float, acc: float, jerk: float) -> Profile:
        if distance_m <= 0.0:
            return cls(0.0, jerk, acc, 0.0, 0.0, 0.0)
        tj = acc / jerk
        if speed < acc * tj:            # the speed limit is reached before the acceleration limit
            tj = math.sqrt(speed / jerk)
            acc = jerk * tj
        ta = speed / acc - tj           # constant-acceleration time to reach `speed`
        d_acc = speed * (2.0 * tj + ta)  # distance of the acceleration and deceleration halves together
        if d_acc <= distance_m:
            return cls(distance_m, jerk, acc, tj, ta, (distance_m - d_acc) / speed)
        # no cruise: find the peak speed that makes the two halves exactly the distance
        # with acc reached (ta > 0): D = v (2 tj + v/acc - tj) = v tj + v^2/acc
        v = (-tj + math.sqrt(tj * tj + 4.0 * distance_m / acc)) * acc / 2.0
        if v >= acc * tj:
            return cls(distance_m, jerk, acc, tj, v / acc - tj, 0.0)
        # nor the acceleration limit: pure jerk phases, D = 2 j tj^3
        tj = (distance_m / (2.0 * jerk)) ** (1.0 / 3.0)
        return cls(distance_m, jerk, jerk * tj, tj, 0.0, 0.0)

    @property
    def duration_s(self) -> float:
        return 4.0 * self.tj + 2.0 * self.ta + self.tv

    def sample(self, t: float) -> tuple[float, float, float]:
        """(s, ds/dt, d2s/dt2) at ``t`` s after the start; s = distance after the end."""
        if self.distance_m <= 0.0 or t >= self.duration_s:
            return self.distance_m, 0.0, 0.0
        if t <= 0.0:
            return 0.0, 0.0, 0.0
        half = 2.0 * self.tj + self.ta
        if t > half + self.tv:  # the deceleration half mirrors the acceleration half
            s, v, a = self._accelerating(self.duration_s - t)
            return self.distance_m - s, v, -a
        if t > half:
            s, v, _ = self._accelerating(half)
            return s + v * (t - half), v, 0.0
        return self._accelerating(t)

    def _accelerating(self, t: float) -> tuple[float, float, float]:
        """(s, v, a) in the acceleration half (0 <= t <= 2 tj + ta)."""
        j, tj, ta, a_max = self.jerk, self.tj, self.ta, self.acc
        if t <= tj:
            return j * t ** 3 / 6.0, j * t * t / 2.0, j * t
        s1, v1 = j * tj ** 3 / 6.0, j * tj * tj / 2.0
        if t <= tj + ta:
            u = t - tj
            return s1 + v1 * u + a_max * u * u / 2.0, v1 + a_max * u, a_max
        s2, v2 = s1 + v1 * ta + a_max * ta * ta / 2.0, v1 + a_max * ta
        u = t - tj - ta
        return s2 + v2 * u + a_max * u * u / 2.0 - j * u ** 3 / 6.0, v2 + a_max * u - j * u * u / 2.0, a_max - j * u


@dataclass(frozen=True)
class Leg:
    """From ``start`` to ``end`` (NED, m), leaving at ``t0_s``, along ``profile``."""

    start: Vec3
    end: Vec3
    t0_s: float
    profile: Profile

    @classmethod
    def between(cls, start, end, t0_s: float, speed_xy: float, speed_up: float, speed_down: float, acc: float,
                jerk: float) -> Leg:
        """The leg with its speed the highest that keeps the horizontal part within ``speed_xy`` and the
        vertical within ``speed_up`` / ``speed_down``; ``acc`` and ``jerk`` limit the path's own."""
        start, end = _vec(start), _vec(end)
        d = [e - s for s, e in zip(start, end)]
        dist = math.sqrt(sum(c * c for c in d))
        if dist == 0.0:
            return cls(start, end, t0_s, Profile.plan(0.0, 1.0, 1.0, 1.0))
        hor, ver = math.hypot(d[0], d[1]) / dist, abs(d[2]) / dist
        vz = speed_up if d[2] < 0.0 else speed_down
        speed = min(speed_xy / hor if hor > 0.0 else math.inf, vz / ver if ver > 0.0 else math.inf)
        return cls(start, end, t0_s, Profile.plan(dist, speed, acc, jerk))

    def sample(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        """(position, velocity, acceleration) at ``t_s``."""
        s, v, a = self.profile.sample(t_s - self.t0_s)
        dist = self.profile.distance_m
        if dist == 0.0:
            return self.end, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        u = [(e - b) / dist for b, e in zip(self.start, self.end)]
        pos = tuple(b + s * c for b, c in zip(self.start, u))
        return pos, tuple(v * c for c in u), tuple(a * c for c in u)

    def done(self, t_s: float) -> bool:
        return t_s - self.t0_s >= self.profile.duration_s


def _vec(v) -> Vec3:
    return (float(v[0]), float(v[1]), float(v[2]))


# --- pass-through waypoints: the next leg blends in before the last one ends ---------------------------
#
# PX4 multicopters do not stop at a waypoint without hold time: the speed there follows the angle between
# the legs (FlightTaskAuto's computeXYSpeedFromWaypoints: computeMaxSpeedInWaypoint, the lateral
# acceleration MPC_XY_TRAJ_P * MPC_ACC_HOR on a circle tangent to both legs NAV_ACC_RAD from the corner),
# and the next leg starts inside the acceptance radius. Here the blend is a superposition: the next leg's
# S-curve (from rest at the corner) starts ``overlap`` s before the last one ends, and the reference is
# the sum of the two, p = p1(t) + (p2(t) - corner). Both pieces are smooth, so the sum has continuous
# velocity and acceleration; with the legs at A / k and J / k, k = max(1, 2 sin(turn / 2)) (the navigator
# takes the largest k of a run of waypoints flown through, so that alike legs blend), the sum keeps
# within A and J (|a2 u2 - a1 u1| <= 2 sin(turn / 2) max(a1, a2) while the first decelerates and the
# second accelerates). The overlap is the longest one that keeps the speed in the middle of the blend
# within PX4's cornering speed and the path within NAV_ACC_RAD of the two legs.


def turn_angle(a, corner, b) -> float:
    """The angle the path turns through at ``corner`` going a -> corner -> b (0 straight on, pi back)."""
    u = [c - p for p, c in zip(a, corner)]
    w = [q - c for c, q in zip(corner, b)]
    nu, nw = math.sqrt(sum(x * x for x in u)), math.sqrt(sum(x * x for x in w))
    if nu == 0.0 or nw == 0.0:
        return math.pi   # no direction: treat as a reversal (stop there)
    cos = sum(x * y for x, y in zip(u, w)) / (nu * nw)
    return math.acos(max(-1.0, min(1.0, cos)))


def cornering_speed(turn_rad: float, accept_m: float, acc: float, traj_p: float, cruise: float) -> float:
    """PX4's speed through a waypoint: sqrt(MPC_XY_TRAJ_P * MPC_ACC_HOR * NAV_ACC_RAD * tan(alpha / 2)),
    alpha = pi - turn the angle between the legs at the corner, within the cruise speed; 0 for a reversal."""
    alpha = math.pi - turn_rad
    if alpha <= 1e-9:
        return 0.0
    if alpha >= math.pi - 1e-9:
        return cruise
    return min(cruise, math.sqrt(traj_p * acc * accept_m * math.tan(alpha / 2.0)))


def limit_scale(turn_rad: float) -> float:
    """k = max(1, 2 sin(turn / 2)): legs meeting at a blended corner plan with A / k and J / k."""
    return max(1.0, 2.0 * math.sin(turn_rad / 2.0))


def _speed_at(profile: Profile, t: float) -> float:
    return profile.sample(t)[1]


def _distance_at(profile: Profile, t: float) -> float:
    return profile.sample(t)[0]


def blend_overlap(first: Profile, second: Profile, turn_rad: float, corner_speed: float, accept_m: float) -> float:
    """How long before ``first`` ends ``second`` starts (s): the longest overlap, at most the first's
    deceleration and the second's acceleration, that keeps the speed at the middle of the blend within
    ``corner_speed`` and the path within ``accept_m`` of the legs. 0 (stop at the corner) for a reversal."""
    if corner_speed <= 0.0 or first.distance_m <= 0.0 or second.distance_m <= 0.0:
        return 0.0
    t1 = first.duration_s
    longest = min(2.0 * first.tj + first.ta, 2.0 * second.tj + second.ta)
    cos = math.cos(turn_rad)

    def fits(tau: float) -> bool:
        v1, v2 = _speed_at(first, t1 - tau / 2.0), _speed_at(second, tau / 2.0)
        speed = math.sqrt(max(v1 * v1 + v2 * v2 + 2.0 * v1 * v2 * cos, 0.0))
        reach = first.distance_m - _distance_at(first, t1 - tau) + _distance_at(second, tau)  # r1 + s2 bound
        cut = reach / 2.0 * math.sin(turn_rad) if turn_rad <= math.pi / 2.0 else reach
        return speed <= corner_speed * (1.0 + 1e-9) and cut <= accept_m

    if fits(longest):
        return longest
    lo, hi = 0.0, longest          # fits(lo); both tests grow with the overlap
    for _ in range(50):
        mid = (lo + hi) / 2.0
        lo, hi = (mid, hi) if fits(mid) else (lo, mid)
    return lo


@dataclass(frozen=True)
class Blend:
    """A leg with the end of the one before it still running: the reference is their sum."""

    leg: Leg
    previous: Leg | None = None

    def sample(self, t_s: float) -> tuple[Vec3, Vec3, Vec3]:
        pos, vel, acc = self.leg.sample(t_s)
        if self.previous is None or self.previous.done(t_s):
            return pos, vel, acc
        p1, v1, a1 = self.previous.sample(t_s)
        end = self.previous.end   # the corner, where the new leg starts
        return (tuple(p + q - e for p, q, e in zip(pos, p1, end)), tuple(x + y for x, y in zip(vel, v1)),
                tuple(x + y for x, y in zip(acc, a1)))

    def done(self, t_s: float) -> bool:
        return self.leg.done(t_s) and (self.previous is None or self.previous.done(t_s))
