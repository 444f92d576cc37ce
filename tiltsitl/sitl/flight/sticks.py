"""MANUAL_CONTROL in POSCTL (QGroundControl's virtual joystick, gamepads), PX4's stick reading, and the
extra axes of a fully actuated vehicle.

PX4's mapping: x (pitch stick, forward +1000) and y (roll stick, right +1000) are the horizontal speed in
the heading frame, up to MPC_VEL_MANUAL; z is the throttle, 0..1000 with 500 in the middle (PX4 reads
z / 500 - 1), its deflection the climb or descent speed up to MPC_Z_V_AUTO_UP / MPC_Z_V_AUTO_DN; r the
yaw rate up to MPC_MAN_Y_MAX. Within MPC_HOLD_DZ of the centre an axis is zero; with every axis there,
the position is held (the held point is where the sticks left it: the point is carried along at the
commanded speed, so the loop tracks it with the speed as feed-forward and stops where it is let go).

The extra axes (``enabled_extensions`` bit 0: ``s``, the pitch-only axis; bit 1: ``t``, the roll-only
axis, each -1000..1000) tilt the body to +-MIS_TILT_MAX while the position holds: this vehicle is fully
actuated, so tilting does not move it. Without them the body is level.

MANUAL_CONTROL older than COM_RC_LOSS_T counts as centred sticks (the vehicle holds, and says so once).
A value out of its range or a target_system of another vehicle is refused (``SetpointError``).

ALTCTL (``Sticks.altitude``) reads them as PX4's FlightTaskManualAltitude does (src/modules/flight_mode_manager/
tasks/ManualAltitude, tasks/Utility/StickTiltXY.cpp): x and y, limited to unit length and without deadzone,
are a horizontal acceleration of g tan(MPC_MAN_TILT_MAX) at full stick in the heading frame, the body tilted
as a multicopter's would be to make it (``tilt_for``); nothing holds the place, so the vehicle keeps the speed
it has and drifts. z past MPC_HOLD_DZ, through PX4's expo (MPC_Z_MAN_EXPO), is the climb rate up to
MPC_Z_VEL_MAX_UP (descent MPC_Z_VEL_MAX_DN), near the ground limited as PX4's _respectGroundSlowdown does
(``ground_slowdown``: the height above home is the distance to the ground here); centred, the altitude is
held where it was let go. The held height is carried along as in POSCTL, never more than ``lead_m`` below
the vehicle: LEAD_M in the air (more than the loop's lag at full descent), nothing on the ground (the caller
says so), so that a throttle held down there does not press the target into the ground, which the force
observer would take for a disturbance to wind against. r is the yaw rate as in POSCTL.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from tiltsitl.base.layout import ATT_MODE_ATTITUDE, POS_MODE_ALTITUDE, POS_MODE_POSITION
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.sitl.flight.setpoints import AttitudeTarget, PositionTarget, SetpointError, rotate_yaw

FULL = 1000.0
LEAD_M = 1.0   # ALTCTL in the air: the held height at most this below the vehicle (the lag v / k is 0.75 m)
PITCH_AXIS_VALID, ROLL_AXIS_VALID = 1, 2   # enabled_extensions bits of s and t


def expo(u: float, e: float) -> float:
    """PX4's math::expo: (1 - e) u + e u^3, u and e clipped to their ranges (-1..1, 0..1)."""
    u, e = max(-1.0, min(1.0, u)), max(0.0, min(1.0, e))
    return (1.0 - e) * u + e * u ** 3


def deadzone(u: float, dz: float) -> float:
    """PX4's math::deadzone: 0 within dz of the centre, past it rescaled to reach 1 at full stick."""
    return 0.0 if abs(u) <= dz else math.copysign((abs(u) - dz) / (1.0 - dz), u)


def interpolate(x: float, x_low: float, x_high: float, y_low: float, y_high: float) -> float:
    """PX4's math::interpolate: y_low below x_low, y_high above x_high, linear between."""
    if x <= x_low:
        return y_low
    if x >= x_high:
        return y_high
    return y_low + (x - x_low) * (y_high - y_low) / (x_high - x_low)


def ground_slowdown(height_m: float, params) -> tuple[float, float]:
    """(climb, descent) rate limits of ALTCTL at ``height_m`` above the ground, m/s: MPC_TKO_SPEED and
    MPC_LAND_SPEED below MPC_LAND_ALT2, MPC_Z_VEL_MAX_UP and _DN above MPC_LAND_ALT1, linear between."""
    get = params.get
    alt2, alt1 = get("MPC_LAND_ALT2"), get("MPC_LAND_ALT1")
    return (interpolate(height_m, alt2, alt1, get("MPC_TKO_SPEED"), get("MPC_Z_VEL_MAX_UP")),
            interpolate(height_m, alt2, alt1, get("MPC_LAND_SPEED"), get("MPC_Z_VEL_MAX_DN")))


def tilt_for(acc_fwd_m_s2: float, acc_right_m_s2: float, g_m_s2: float) -> tuple[float, float]:
    """(roll, pitch) in rad of a multicopter whose thrust makes the horizontal acceleration (heading frame)
    and carries its weight: -z_body along (a_fwd, a_right, -g), so tan(pitch) = -a_fwd / g and
    sin(roll) = a_right / |(a_fwd, a_right, g)|."""
    n = math.sqrt(acc_fwd_m_s2 ** 2 + acc_right_m_s2 ** 2 + g_m_s2 ** 2)
    return math.asin(acc_right_m_s2 / n), math.atan2(-acc_fwd_m_s2, g_m_s2)


@dataclass(frozen=True)
class StickInput:
    """Normalised -1..1: forward, right, up, yaw (clockwise), pitch-only, roll-only; at ``time_s``."""

    forward: float
    right: float
    up: float
    yaw: float
    pitch: float
    roll: float
    time_s: float


def decode(msg, time_s: float) -> StickInput:
    """MANUAL_CONTROL -> StickInput; SetpointError naming the field when a value is out of range."""
    def axis(name: str, lo: float = -FULL, hi: float = FULL) -> float:
        v = float(getattr(msg, name))
        if not lo <= v <= hi:
            raise SetpointError(f"{name} {v:g} is outside {lo:g}..{hi:g}", name)
        return v
    ext = int(getattr(msg, "enabled_extensions", 0))
    pitch = axis("s") / FULL if ext & PITCH_AXIS_VALID else 0.0
    roll = axis("t") / FULL if ext & ROLL_AXIS_VALID else 0.0
    return StickInput(axis("x") / FULL, axis("y") / FULL, axis("z", 0.0, FULL) / (FULL / 2) - 1.0,
                      axis("r") / FULL, pitch, roll, time_s)


class Sticks:
    """The held point, carried along by the sticks. ``start`` on entering POSCTL; ``target(t)`` each step."""

    def __init__(self, params):
        self._params = params
        self.input: StickInput | None = None
        self.lost_said = False
        self._pos = (0.0, 0.0, 0.0)
        self._yaw = 0.0
        self._t = 0.0

    def start(self, pos_ned, yaw_rad: float, time_s: float) -> None:
        self._pos, self._yaw, self._t = tuple(float(v) for v in pos_ned), float(yaw_rad), time_s

    def receive(self, msg, time_s: float) -> None:
        self.input = decode(msg, time_s)
        self.lost_said = False

    def fresh(self, time_s: float) -> bool:
        return self.input is not None and time_s - self.input.time_s <= self._params.get("COM_RC_LOSS_T")

    def _deadband(self, v: float) -> float:
        return deadzone(v, self._params.get("MPC_HOLD_DZ"))

    def altitude(self, time_s: float, z_now_m: float, g_m_s2: float,
                 lead_m: float = LEAD_M) -> tuple[PositionTarget, AttitudeTarget]:
        """ALTCTL's targets at ``time_s`` (see the module) for a vehicle at height ``z_now_m`` (NED), the held
        height at most ``lead_m`` below it."""
        get = self._params.get
        s = self.input if self.fresh(time_s) else None
        dt, self._t = max(time_s - self._t, 0.0), time_s
        if s is None:
            fwd = right = vz = rate = 0.0
        else:
            fwd, right = s.forward, s.right
            length = math.hypot(fwd, right)
            if length > 1.0:   # PX4's limitStickUnitLengthXY
                fwd, right = fwd / length, right / length
            up = expo(deadzone(s.up, get("MPC_HOLD_DZ")), get("MPC_Z_MAN_EXPO"))
            vz = -up * (get("MPC_Z_VEL_MAX_UP") if up > 0.0 else get("MPC_Z_VEL_MAX_DN"))
            climb_max, descent_max = ground_slowdown(-z_now_m, self._params)
            vz = min(max(vz, -climb_max), descent_max)
            rate = self._deadband(s.yaw) * math.radians(get("MPC_MAN_Y_MAX"))
        acc = math.tan(math.radians(get("MPC_MAN_TILT_MAX"))) * g_m_s2
        acc_fwd, acc_right = fwd * acc, right * acc
        x, y, z = self._pos
        z = z + vz * dt
        if z > z_now_m + lead_m:   # held against the ground (or the lead): it does not move, nor asks to
            z, vz = z_now_m + lead_m, 0.0
        self._pos = (x, y, z)
        self._yaw = math.remainder(self._yaw + rate * dt, math.tau)
        acc_ned = rotate_yaw((acc_fwd, acc_right, 0.0), self._yaw)
        pos = PositionTarget(POS_MODE_ALTITUDE, (math.nan, math.nan, self._pos[2]), (0.0, 0.0, vz), acc_ned,
                             self._yaw, rate, time_s)
        roll, pitch = tilt_for(acc_fwd, acc_right, g_m_s2)
        return pos, AttitudeTarget(ATT_MODE_ATTITUDE, quat_from_euler(roll, pitch, self._yaw), (0.0, 0.0, rate),
                                   time_s)

    def target(self, time_s: float) -> tuple[PositionTarget, AttitudeTarget | None]:
        get = self._params.get
        s = self.input if self.fresh(time_s) else None
        dt, self._t = max(time_s - self._t, 0.0), time_s
        if s is None:
            vel, rate, tilt = (0.0, 0.0, 0.0), 0.0, (0.0, 0.0)
        else:
            fwd, right, up, yaw = (self._deadband(v) for v in (s.forward, s.right, s.up, s.yaw))
            v_xy = get("MPC_VEL_MANUAL")
            vz = -up * (get("MPC_Z_V_AUTO_UP") if up > 0.0 else get("MPC_Z_V_AUTO_DN"))
            vel = rotate_yaw((fwd * v_xy, right * v_xy, vz), self._yaw)
            rate = yaw * math.radians(get("MPC_MAN_Y_MAX"))
            tilt = (s.roll * math.radians(get("MIS_TILT_MAX")), s.pitch * math.radians(get("MIS_TILT_MAX")))
        self._pos = tuple(p + v * dt for p, v in zip(self._pos, vel))
        self._yaw = math.remainder(self._yaw + rate * dt, math.tau)
        pos = PositionTarget(POS_MODE_POSITION, self._pos, tuple(vel), (0.0, 0.0, 0.0), self._yaw, rate, time_s)
        if tilt == (0.0, 0.0):
            return pos, None
        return pos, AttitudeTarget(ATT_MODE_ATTITUDE, quat_from_euler(tilt[0], tilt[1], self._yaw),
                                   (0.0, 0.0, rate), time_s)
