"""AUTO.FOLLOW_TARGET: follow a target that reports itself in FOLLOW_TARGET messages (MAVSDK's FollowMe,
QGroundControl's follow me), as PX4's flight task does.

PX4's sources (src/modules/flight_mode_manager/tasks/AutoFollowTarget): the target estimator
(follow_target_estimator/TargetEstimator.cpp) is an alpha-beta-gamma filter on the reported position and
velocity, its gains from FLW_TGT_RS (``gains``), predicted between the messages (``predict``), a position
fused at most every 0.5 s and a velocity every 0.1 s, the acceleration saturated at 20 m/s^2; after 3 s
without a message the target counts as stopped (velocity and acceleration zero). The flight task
(FlightTaskAutoFollowTarget.cpp) smooths that estimate with a second-order reference model (1 rad/s,
damping 0.7071, ``smooth``), takes the target's course from its velocity once both the smoothed and the
raw speed reach 1 m/s (``course``), turns the orbit angle course + FLW_TGT_FA towards it no faster than
FLW_TGT_MAX_VEL / FLW_TGT_DST (``turn_orbit``; PX4 shapes that turn with a jerk-limited profile, here its
rate limit only), and asks for the point FLW_TGT_DST from the target at that angle, FLW_TGT_HT above home
(FLW_TGT_ALT_M 0 and 1: the ground is flat at home here) or above the target (2) (``follow_point``), with
the target's smoothed velocity plus the orbit's tangential speed as feed-forward, the nose on the target
(``facing``). Horizontally it moves only once within 3 m of that height (it climbs first, holding its
place); below 1 m above the ground (home's height here) it only climbs, at 0.5 m/s (PX4's emergency
ascent). Before any target is known it holds where the mode began. The orbit angle starts at the bearing
the vehicle has from the target, and so does the course (the course + FLW_TGT_FA is that bearing): a target
that does not move is followed from where the vehicle is, at FLW_TGT_DST.

The maths are pure functions of tuples; ``FollowTarget`` is the thin shell that keeps the state between
the vehicle's logic steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from tiltsitl.base.geodesy import Home, geodetic_to_ned
from tiltsitl.base.layout import POS_MODE_POSITION, POS_MODE_VELOCITY
from tiltsitl.sitl.flight.setpoints import PositionTarget, SetpointError, hold

Vec3 = tuple[float, float, float]
ZERO3: Vec3 = (0.0, 0.0, 0.0)

# TargetEstimator.hpp
STALE_S = 3.0                   # GPS_MESSAGE_STALE_TIMEOUT_MS
POS_FUSION_MIN_S = 0.5          # MINIMUM_TIME_BETWEEN_POS_FUSIONS_MS
VEL_FUSION_MIN_S = 0.1          # MINIMUM_TIME_BETWEEN_VEL_FUSIONS_MS
ACC_SATURATION_M_S2 = 20.0      # ACCELERATION_SATURATION
MIN_RESPONSIVENESS = 0.1        # update_filter_gains constrains FLW_TGT_RS to 0.1..1
# FlightTaskAutoFollowTarget.hpp
SMOOTH_NATURAL_FREQUENCY_RAD_S = 1.0   # TARGET_POSE_FILTER_NATURAL_FREQUENCY
SMOOTH_DAMPING = 0.7071                # TARGET_POSE_FILTER_DAMPING_RATIO
COURSE_MIN_SPEED_M_S = 1.0             # TARGET_SPEED_DEADZONE_FOR_ORIENTATION_TRACKING
ALT_ACCEPTANCE_M = 3.0                 # ALT_ACCEPTANCE_THRESHOLD
MIN_YAW_DISTANCE_M = 1.0               # MINIMUM_DISTANCE_TO_TARGET_FOR_YAW_CONTROL
MIN_SAFETY_ALTITUDE_M = 1.0            # MINIMUM_SAFETY_ALTITUDE: below it, climb and nothing else
EMERGENCY_ASCENT_M_S = 0.5             # EMERGENCY_ASCENT_SPEED
ALT_MODE_TRACK_TARGET = 2              # FLW_TGT_ALT_M: 2 the target's altitude (3D)
MAX_TARGET_SPEED_M_S = 100.0           # a FOLLOW_TARGET velocity beyond this is a mistake (refused)


@dataclass(frozen=True)
class Gains:
    """The estimator's gains: position fusion G_p, H_p, K_p; velocity fusion G_v, H_v."""

    g_p: float
    h_p: float
    k_p: float
    g_v: float
    h_v: float


def gains(responsiveness: float) -> Gains:
    """TargetEstimator::update_filter_gains: beta_p = r^(1/3) (r = FLW_TGT_RS within 0.1..1), beta_v = 0.9
    beta_p; the alpha-beta-gamma gains of a critically damped filter (G = 1 - beta^3 ...)."""
    r = min(max(responsiveness, MIN_RESPONSIVENESS), 1.0)
    b = r ** (1.0 / 3.0)
    bv = 0.9 * b
    return Gains(1.0 - b ** 3, 1.5 * (1.0 - b) ** 2 * (1.0 + b), 0.5 * (1.0 - b) ** 3, 1.0 - bv * bv, (1.0 - bv) ** 2)


@dataclass(frozen=True)
class Estimate:
    """The target estimator's state, local NED."""

    pos: Vec3
    vel: Vec3
    acc: Vec3


def predict(e: Estimate, dt: float) -> Estimate:
    """TargetEstimator::prediction_update: constant acceleration over dt."""
    pos = tuple(p + v * dt + 0.5 * a * dt * dt for p, v, a in zip(e.pos, e.vel, e.acc))
    vel = tuple(v + a * dt for v, a in zip(e.vel, e.acc))
    return Estimate(pos, vel, e.acc)


def fuse_position(e: Estimate, measured: Vec3, dt: float, k: Gains) -> Estimate:
    """The position update (dt: since the last position fusion)."""
    r = [m - p for m, p in zip(measured, e.pos)]
    return Estimate(tuple(p + k.g_p * d for p, d in zip(e.pos, r)),
                    tuple(v + k.h_p / dt * d for v, d in zip(e.vel, r)),
                    _saturated(tuple(a + 2.0 * k.k_p / (dt * dt) * d for a, d in zip(e.acc, r))))


def fuse_velocity(e: Estimate, measured: Vec3, dt: float, k: Gains) -> Estimate:
    """The velocity update (dt: since the last velocity fusion)."""
    r = [m - v for m, v in zip(measured, e.vel)]
    return Estimate(e.pos, tuple(v + k.g_v * d for v, d in zip(e.vel, r)),
                    _saturated(tuple(a + k.h_v / dt * d for a, d in zip(e.acc, r))))


def _saturated(acc: Vec3) -> Vec3:
    n = math.sqrt(sum(a * a for a in acc))
    return acc if n <= ACC_SATURATION_M_S2 else tuple(a * ACC_SATURATION_M_S2 / n for a in acc)


def smooth(pos: Vec3, vel: Vec3, pos_in: Vec3, vel_in: Vec3, dt: float) -> tuple[Vec3, Vec3]:
    """One step of PX4's second-order reference model with a rate input: x'' = wn^2 (u - x) + 2 zeta wn
    (u' - x'), as (position, velocity) after dt, the input (u, u') the estimate at the step's end, taken as a
    ramp of slope u' over the step (the exact solution of the linear system for that input, stable for
    any dt)."""
    wn, z = SMOOTH_NATURAL_FREQUENCY_RAD_S, SMOOTH_DAMPING
    out_p, out_v = [], []
    for x, v, u, du in zip(pos, vel, pos_in, vel_in):
        # error e = x - u(t) with u(t) = u - du (dt - t): e'' + 2 z wn e' + wn^2 e = 0 (underdamped: z < 1)
        e0, de0 = x - (u - du * dt), v - du
        wd = wn * math.sqrt(1.0 - z * z)
        decay = math.exp(-z * wn * dt)
        c, s = math.cos(wd * dt), math.sin(wd * dt)
        b = (de0 + z * wn * e0) / wd
        e = decay * (e0 * c + b * s)
        de = -z * wn * e + decay * wd * (b * c - e0 * s)
        out_p.append(u + e)
        out_v.append(du + de)
    return tuple(out_p), tuple(out_v)


def course(current_rad: float, vel_smoothed: Vec3, vel_raw: Vec3) -> float:
    """The target's course: the direction of its horizontal velocity once both speeds reach
    COURSE_MIN_SPEED_M_S, else the course it had."""
    if math.hypot(vel_smoothed[0], vel_smoothed[1]) >= COURSE_MIN_SPEED_M_S and \
            math.hypot(vel_raw[0], vel_raw[1]) >= COURSE_MIN_SPEED_M_S:
        return math.atan2(vel_smoothed[1], vel_smoothed[0])
    return current_rad


def turn_orbit(angle_rad: float, goal_rad: float, max_rate_rad_s: float, dt: float) -> tuple[float, float]:
    """(orbit angle, its rate) after dt turning the short way towards ``goal_rad`` at most max_rate."""
    err = math.remainder(goal_rad - angle_rad, math.tau)
    step = max_rate_rad_s * dt
    if abs(err) <= step:
        return math.remainder(goal_rad, math.tau), (err / dt if dt > 0.0 else 0.0)
    return math.remainder(angle_rad + math.copysign(step, err), math.tau), math.copysign(max_rate_rad_s, err)


def follow_point(target_pos: Vec3, orbit_rad: float, distance_m: float, height_m: float, alt_mode: int) -> Vec3:
    """Where the vehicle should be: ``distance_m`` from the target at the orbit angle (clockwise from north),
    ``height_m`` above home (home is z = 0) or, in ALT_MODE_TRACK_TARGET, above the target."""
    z = target_pos[2] - height_m if alt_mode == ALT_MODE_TRACK_TARGET else -height_m
    return (target_pos[0] + distance_m * math.cos(orbit_rad), target_pos[1] + distance_m * math.sin(orbit_rad), z)


def facing(drone_pos, target_pos: Vec3, yaw_rad: float) -> float:
    """The yaw that points the nose at the target; ``yaw_rad`` within MIN_YAW_DISTANCE_M of it."""
    dn, de = target_pos[0] - drone_pos[0], target_pos[1] - drone_pos[1]
    return math.atan2(de, dn) if math.hypot(dn, de) > MIN_YAW_DISTANCE_M else yaw_rad


@dataclass(frozen=True)
class Measurement:
    """One FOLLOW_TARGET, local NED: position, velocity (None when not reported), arrival time."""

    pos: Vec3
    vel: Vec3 | None
    time_s: float


def decode(msg, home: Home, time_s: float) -> Measurement:
    """FOLLOW_TARGET -> Measurement. est_capabilities bit 0 (POS) must be set, bit 1 (VEL) for the velocity
    to be used (PX4 reads vel when it is finite). Raises SetpointError naming the field at fault."""
    caps = int(msg.est_capabilities)
    if not caps & 1:
        raise SetpointError("est_capabilities has no position (bit 0)", "est_capabilities")
    lat, lon, alt = msg.lat / 1e7, msg.lon / 1e7, float(msg.alt)
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise SetpointError(f"lat/lon {lat:g}, {lon:g} deg out of range", "lat")
    if not math.isfinite(alt):
        raise SetpointError("alt is not finite", "alt")
    n, e, d = geodetic_to_ned(lat, lon, alt, home)
    vel = None
    if caps & 2 and all(math.isfinite(v) for v in msg.vel):
        vel = tuple(float(v) for v in msg.vel)
        if math.sqrt(sum(v * v for v in vel)) > MAX_TARGET_SPEED_M_S:
            raise SetpointError(f"vel beyond {MAX_TARGET_SPEED_M_S:g} m/s", "vel")
    return Measurement((float(n), float(e), float(d)), vel, time_s)


class FollowTarget:
    """The target estimator and the follow task of one vehicle. ``receive`` each FOLLOW_TARGET;
    ``start`` on entering the mode; ``target(t, pos, yaw)`` each step for the position target."""

    def __init__(self, params):
        self._params = params
        self._pending: Measurement | None = None
        self.estimate: Estimate | None = None
        self._t = 0.0
        self._last_msg_s = -math.inf
        self._last_pos = self._last_vel = None          # (value, time) of the last fusions
        self._smooth: tuple[Vec3, Vec3] | None = None
        self._orbit = self._course = 0.0
        self._anchor = hold(ZERO3, 0.0, 0.0)
        self._yaw = 0.0
        self._task_t = 0.0

    def receive(self, msg, home: Home, time_s: float) -> None:
        """A FOLLOW_TARGET: fused at once, in every mode (PX4's estimator runs apart from the flight task)."""
        self._pending = decode(msg, home, time_s)
        self.update(time_s)

    def start(self, pos_ned, yaw_rad: float, time_s: float) -> None:
        """Entering AUTO.FOLLOW_TARGET: hold here until a target is known; smoothing and orbit afresh."""
        self._anchor = hold(pos_ned, yaw_rad, time_s)
        self._yaw, self._task_t = float(yaw_rad), time_s
        self._smooth = None

    def update(self, time_s: float) -> Estimate | None:
        """The target estimator brought to ``time_s``: predicted, then the pending message fused."""
        e = self.estimate
        if e is not None:   # predicted no further than the target is believed to move (STALE_S after a message)
            until = min(time_s, self._last_msg_s + STALE_S)
            if until > self._t:
                e = predict(e, until - self._t)
            if time_s >= self._last_msg_s + STALE_S:
                e = replace(e, vel=ZERO3, acc=ZERO3)     # the target is taken to have stopped
        self._t = time_s
        m, self._pending = self._pending, None
        if m is not None:
            k = gains(self._params.get("FLW_TGT_RS"))
            if e is None:
                e = Estimate(m.pos, m.vel or ZERO3, ZERO3)
                self._last_pos = self._last_vel = (None, -math.inf)
            self._last_msg_s = m.time_s
            value, t = self._last_pos
            if m.time_s - t > POS_FUSION_MIN_S and (m.pos != value or m.time_s - t > 2.0 * POS_FUSION_MIN_S):
                e = fuse_position(e, m.pos, min(max(m.time_s - t, 1e-3), 20.0), k)
                self._last_pos = (m.pos, m.time_s)
            value, t = self._last_vel
            if m.vel is not None and m.time_s - t > VEL_FUSION_MIN_S and \
                    (m.vel != value or m.time_s - t > 2.0 * VEL_FUSION_MIN_S):
                e = fuse_velocity(e, m.vel, min(max(m.time_s - t, 1e-3), 20.0), k)
                self._last_vel = (m.vel, m.time_s)
        self.estimate = e
        return e

    def _limited(self, here, point, vel) -> tuple[tuple, tuple]:
        get = self._params.get
        return within_speed(here, point, vel, (get("POS_K_X"), get("POS_K_Z")), get("MPC_XY_VEL_MAX"),
                            get("MPC_Z_VEL_MAX_UP"), get("MPC_Z_VEL_MAX_DN"), bool(get("CTL_FF_VEL")))

    def target(self, time_s: float, pos_ned, yaw_rad: float) -> PositionTarget:
        """The position target at ``time_s`` for a vehicle at ``pos_ned`` heading ``yaw_rad``."""
        e = self.update(time_s)
        dt, self._task_t = max(time_s - self._task_t, 0.0), time_s
        if e is None:
            return self._anchor
        get = self._params.get
        distance = get("FLW_TGT_DST")
        here = tuple(float(v) for v in pos_ned)
        if self._smooth is None:   # first estimate in this mode: start the orbit from where the vehicle is
            self._smooth = (e.pos, e.vel)
            self._orbit = math.atan2(here[1] - e.pos[1], here[0] - e.pos[0])
            self._course = self._orbit - math.radians(get("FLW_TGT_FA"))
        else:
            self._smooth = smooth(*self._smooth, e.pos, e.vel, dt)
        pos_s, vel_s = self._smooth
        self._course = course(self._course, vel_s, e.vel)
        goal = self._course + math.radians(get("FLW_TGT_FA"))
        self._orbit, rate = turn_orbit(self._orbit, goal, get("FLW_TGT_MAX_VEL") / distance, dt)
        point = follow_point(pos_s, self._orbit, distance, get("FLW_TGT_HT"), int(get("FLW_TGT_ALT_M")))
        self._yaw = facing(here, pos_s, self._yaw)
        if -here[2] < MIN_SAFETY_ALTITUDE_M:   # too close to the ground: up, whatever the target does
            return PositionTarget(POS_MODE_VELOCITY, (math.nan,) * 3, (0.0, 0.0, -EMERGENCY_ASCENT_M_S), ZERO3,
                                  self._yaw, 0.0, time_s)
        if abs(point[2] - here[2]) >= ALT_ACCEPTANCE_M:   # the height first, holding the place
            point, _ = self._limited(here, (here[0], here[1], point[2]), ZERO3)
            return PositionTarget(POS_MODE_POSITION, point, ZERO3, ZERO3, self._yaw, 0.0, time_s)
        tangential = (-math.sin(self._orbit) * rate * distance, math.cos(self._orbit) * rate * distance)
        vel = (vel_s[0] + tangential[0], vel_s[1] + tangential[1],
               vel_s[2] if int(get("FLW_TGT_ALT_M")) == ALT_MODE_TRACK_TARGET else 0.0)
        point, vel = self._limited(here, point, vel)
        return PositionTarget(POS_MODE_POSITION, point, vel, ZERO3, self._yaw, 0.0, time_s)


def within_speed(here, point, vel_ff, gains, xy_max_m_s: float, up_max_m_s: float, down_max_m_s: float,
                 feed_forward: bool) -> tuple[tuple, tuple]:
    """The position target ``point`` (NED, m) and its velocity feed-forward ``vel_ff`` (m/s) moved so that the
    position loop asks no more speed than PX4's position controller allows (PositionControl::_positionControl:
    ``gains`` (k_xy, k_z) times the error plus the feed-forward, limited horizontally to MPC_XY_VEL_MAX with the
    feed-forward first (ControlMath::constrainXY) and vertically to MPC_Z_VEL_MAX_UP / _DN). The paper's loop
    asks k (p_d - p) (plus v_ff only with CTL_FF_VEL, ``feed_forward``): the error is shortened, along its own
    direction, to the speed left. A target 30 m away is then flown to at the limit, not at k x 30 m/s."""
    k_xy, k_z = gains
    ff = vel_ff
    ff_xy = math.hypot(ff[0], ff[1])
    if ff_xy > xy_max_m_s:
        ff = (ff[0] * xy_max_m_s / ff_xy, ff[1] * xy_max_m_s / ff_xy, ff[2])
        ff_xy = xy_max_m_s
    left = xy_max_m_s - (ff_xy if feed_forward else 0.0)
    e = (point[0] - here[0], point[1] - here[1])
    e_xy = math.hypot(*e)
    scale = left / (k_xy * e_xy) if k_xy * e_xy > left and e_xy > 0.0 else 1.0
    ff_z = ff[2] if feed_forward else 0.0
    # NED: down is positive; the loop's vertical speed k_z e_z + ff_z within [-up, down]
    e_z = min(max(point[2] - here[2], (-up_max_m_s - ff_z) / k_z), (down_max_m_s - ff_z) / k_z) if k_z > 0 \
        else point[2] - here[2]
    return (here[0] + e[0] * scale, here[1] + e[1] * scale, here[2] + e_z), ff

