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
