"""Reference trajectories named by kind: time -> setpoint rows with exact analytic derivatives.

A trajectory is a frozen dataclass (one per kind, all in SI units and radians; degrees exist
only in mission files, see ``mission.py``). ``setpoints(spec, t_s, initial)`` samples it into
rows of ``layout.SETPOINT``:

- ``pos_ned_m`` p_d(t), ``vel_ned_m_s`` = dp_d/dt, ``acc_ned_m_s2`` = d^2 p_d/dt^2 (world NED);
- ``quat`` q_d(t) (scalar first, body -> world), ``omega_frd_rad_s`` the body rate of the
  reference frame, q_d_dot = 1/2 q_d o (0, omega) (eq. 4), and ``omega_dot_rad_s2`` = d omega/dt;
- ``pos_mode`` = ``att_mode`` = 0 (track position and attitude).

These feed the outer loops, eq. (15) and eqs. (22)-(23); the derivatives enter the exact derivative
of the outer loops' outputs (v_d_dot = K (p_d_dot - v), and q_e_dot with the reference's rate) that the
inner loops' D term needs, and the optional feed-forwards (CTL_FF_VEL, CTL_FF_RATE). Where a reference jumps (a step, the start of
the circle) the derivatives are those of each piece: zero across the jump itself.

Kinds:
- ``hold``            constant pose.
- ``step``            the run's initial pose until ``step_time_s``, then the target pose.
- ``circle``          eq. (54): p_d = start + [r sin(w tau), r cos(w tau) - r, 0], tau = t - start_s,
                      w = 2 pi / period_s; the start point before start_s; constant attitude.
- ``attitude-sweep``  hold position; ZYX Euler angles centre + A_i s(t) sin(2 pi tau / T_i + phase_i),
                      tau = t - start_s, with the amplitude faded in by a quintic smoothstep s over
                      ramp_s seconds (angle, rate and angular acceleration continuous at the start
                      when ramp_s > 0); the centre attitude before start_s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import ATT_MODE_ATTITUDE, POS_MODE_POSITION, SETPOINT

DEFAULT_RAMP_S = 2.0  # s, fade-in of an attitude sweep when the mission does not say

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


class Pose(NamedTuple):
    """Where a run starts: position (world NED, m) and attitude quaternion (body -> world)."""

    pos_ned_m: Vec3 = (0.0, 0.0, 0.0)
    quat: Quat = (1.0, 0.0, 0.0, 0.0)


REST = Pose()  # on the ground at the home point, level, facing north


class Motion(NamedTuple):
    """A sampled 3-vector signal and its first two time derivatives, each (n, 3)."""

    value: np.ndarray
    rate: np.ndarray
    accel: np.ndarray


class AttitudeMotion(NamedTuple):
    """Sampled attitude q (n, 4), body rate omega (n, 3) and its derivative (n, 3)."""

    quat: np.ndarray
    omega_frd_rad_s: np.ndarray
    omega_dot_rad_s2: np.ndarray


# --- kinds ------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Hold:
    """Hold one pose for the whole run."""

    kind: ClassVar[str] = "hold"
    position_ned_m: Vec3
    attitude_rad: Vec3 = (0.0, 0.0, 0.0)   # ZYX Euler: roll, pitch, yaw

    def position(self, t_s: np.ndarray, initial: Pose) -> Motion:
        return _constant(self.position_ned_m, len(t_s))

    def attitude(self, t_s: np.ndarray, initial: Pose) -> AttitudeMotion:
        return _constant_attitude(_quat(self.attitude_rad), len(t_s))


@dataclass(frozen=True)
class Step:
    """The run's initial pose, then from ``step_time_s`` on the target pose (Fig. 7-9, cases c, d)."""

    kind: ClassVar[str] = "step"
    position_ned_m: Vec3
    attitude_rad: Vec3 = (0.0, 0.0, 0.0)
    step_time_s: float = 0.0

    def position(self, t_s: np.ndarray, initial: Pose) -> Motion:
        after = (t_s >= self.step_time_s)[:, None]
        p = np.where(after, np.asarray(self.position_ned_m, float), np.asarray(initial.pos_ned_m, float))
        return _constant(p, len(t_s))

    def attitude(self, t_s: np.ndarray, initial: Pose) -> AttitudeMotion:
        after = (t_s >= self.step_time_s)[:, None]
        q = np.where(after, np.asarray(_quat(self.attitude_rad)), np.asarray(initial.quat, float))
        return _constant_attitude(q, len(t_s))


@dataclass(frozen=True)
class Circle:
    """Case a, eq. (54): a horizontal circle entered at ``start_ned_m`` at t = start_s.

    The paper's circle is start [0, 0, -3], radius 5 m, period 20 s (w = pi/10), start_s 5 s;
    its centre lies ``radius_m`` west (-y) of the start point."""

    kind: ClassVar[str] = "circle"
    start_ned_m: Vec3
    radius_m: float
    period_s: float
    start_s: float = 0.0
    attitude_rad: Vec3 = (0.0, 0.0, 0.0)

    def position(self, t_s: np.ndarray, initial: Pose) -> Motion:
        r, w = self.radius_m, 2.0 * math.pi / self.period_s
        on = t_s >= self.start_s
        phase = w * np.where(on, t_s - self.start_s, 0.0)
        s, c, zero = np.sin(phase), np.cos(phase), np.zeros_like(phase)
        offset = np.stack([r * s, r * c - r, zero], axis=1)
        rate = np.stack([r * w * c, -r * w * s, zero], axis=1)
        accel = np.stack([-r * w * w * s, -r * w * w * c, zero], axis=1)
        mask = on[:, None]
        return Motion(np.asarray(self.start_ned_m, float) + offset, rate * mask, accel * mask)

    def attitude(self, t_s: np.ndarray, initial: Pose) -> AttitudeMotion:
        return _constant_attitude(_quat(self.attitude_rad), len(t_s))


@dataclass(frozen=True)
class AttitudeSweep:
    """Case b, rotation on the spot: hold ``position_ned_m`` while each ZYX Euler angle swings

        angle_i(t) = centre_i + amplitude_i s(tau) sin(2 pi tau / period_i + phase_i),  tau = t - start_s,

    where s rises from 0 to 1 over ``ramp_s`` by the quintic smoothstep 10u^3 - 15u^4 + 6u^5
    (ramp_s = 0: full amplitude at once). Before start_s the centre attitude is held."""

    kind: ClassVar[str] = "attitude-sweep"
    position_ned_m: Vec3
    amplitude_rad: Vec3
    period_s: Vec3
    attitude_rad: Vec3 = (0.0, 0.0, 0.0)   # the centre of the swing
    phase_rad: Vec3 = (0.0, 0.0, 0.0)
    start_s: float = 0.0
    ramp_s: float = DEFAULT_RAMP_S

    def position(self, t_s: np.ndarray, initial: Pose) -> Motion:
        return _constant(self.position_ned_m, len(t_s))

    def attitude(self, t_s: np.ndarray, initial: Pose) -> AttitudeMotion:
        tau = np.maximum(t_s - self.start_s, 0.0)[:, None]
        w = 2.0 * math.pi / np.asarray(self.period_s, float)
        arg = w * tau + np.asarray(self.phase_rad, float)
        g, g1, g2 = np.sin(arg), w * np.cos(arg), -w * w * np.sin(arg)
        s, s1, s2 = _smoothstep(tau, self.ramp_s)
        s, s1, s2 = (x * (t_s >= self.start_s)[:, None] for x in (s, s1, s2))
        a = np.asarray(self.amplitude_rad, float)
        angles = np.asarray(self.attitude_rad, float) + a * s * g
        rates = a * (s1 * g + s * g1)
        accels = a * (s2 * g + 2.0 * s1 * g1 + s * g2)
        return euler_motion(Motion(angles, rates, accels))


TrajectorySpec = Hold | Step | Circle | AttitudeSweep
KINDS: dict[str, type] = {cls.kind: cls for cls in (Hold, Step, Circle, AttitudeSweep)}


def setpoints(spec: TrajectorySpec, t_s: np.ndarray, initial: Pose = REST) -> np.ndarray:
    """Sample ``spec`` at times ``t_s`` (s): array (len(t_s), SETPOINT.size), one setpoint row per time.

    ``initial`` is the run's starting pose (what a ``step`` holds before its step time)."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))
    pos, att = spec.position(t, initial), spec.attitude(t, initial)
    rows = np.zeros((len(t), SETPOINT.size))
    rows[:, SETPOINT["pos_ned_m"]] = pos.value
    rows[:, SETPOINT["vel_ned_m_s"]] = pos.rate
    rows[:, SETPOINT["acc_ned_m_s2"]] = pos.accel
    rows[:, SETPOINT["quat"]] = att.quat
    rows[:, SETPOINT["omega_frd_rad_s"]] = att.omega_frd_rad_s
    rows[:, SETPOINT["omega_dot_rad_s2"]] = att.omega_dot_rad_s2
    rows[:, SETPOINT["pos_mode"]] = POS_MODE_POSITION
    rows[:, SETPOINT["att_mode"]] = ATT_MODE_ATTITUDE
    return rows


# --- ZYX Euler kinematics ---------------------------------------------------------------------

def euler_motion(euler: Motion) -> AttitudeMotion:
    """ZYX Euler angles [roll phi, pitch theta, yaw psi] (n, 3), their rates and accelerations ->
    q = q_z(psi) o q_y(theta) o q_x(phi), the body rate omega = E(phi, theta) [phi', theta', psi']
    (the ZYX kinematic matrix) and its exact derivative omega_dot = E [phi'', ...] + E_dot [phi', ...]."""
    (phi, th, _), (dphi, dth, dpsi), (ddphi, ddth, ddpsi) = (np.asarray(x, float).T for x in euler)
    sf, cf, st, ct = np.sin(phi), np.cos(phi), np.sin(th), np.cos(th)
    omega = np.stack([
        dphi - dpsi * st,
        dth * cf + dpsi * sf * ct,
        -dth * sf + dpsi * cf * ct,
    ], axis=1)
    omega_dot = np.stack([
        ddphi - ddpsi * st - dpsi * dth * ct,
        ddth * cf - dth * dphi * sf + ddpsi * sf * ct + dpsi * (dphi * cf * ct - dth * sf * st),
        -ddth * sf - dth * dphi * cf + ddpsi * cf * ct - dpsi * (dphi * sf * ct + dth * cf * st),
    ], axis=1)
    return AttitudeMotion(quat_from_euler(euler.value), omega, omega_dot)


def quat_from_euler(euler_rad: np.ndarray) -> np.ndarray:
    """ZYX Euler angles (n, 3) -> unit quaternions (n, 4), composed from the three elementary turns."""
    e = np.atleast_2d(np.asarray(euler_rad, float))
    q = _axis_quat(e[:, 2], 3)
    for angle, axis in ((e[:, 1], 2), (e[:, 0], 1)):
        q = np.stack(m3.qmul.py_func(tuple(q.T), tuple(_axis_quat(angle, axis).T)), axis=1)
    return q


def _axis_quat(angle_rad: np.ndarray, axis: int) -> np.ndarray:
    """Rotation by ``angle_rad`` about body axis 1 (x), 2 (y) or 3 (z), as quaternions (n, 4)."""
    q = np.zeros((len(angle_rad), 4))
    q[:, 0], q[:, axis] = np.cos(angle_rad / 2.0), np.sin(angle_rad / 2.0)
    return q


# --- small pieces -----------------------------------------------------------------------------

def _quat(euler_rad: Vec3) -> Quat:
    return m3.quat_from_euler(*euler_rad)


def _constant(value, n: int) -> Motion:
    v = np.broadcast_to(np.asarray(value, float), (n, 3))
    return Motion(v, np.zeros((n, 3)), np.zeros((n, 3)))


def _constant_attitude(quat, n: int) -> AttitudeMotion:
    return AttitudeMotion(np.broadcast_to(np.asarray(quat, float), (n, 4)), np.zeros((n, 3)), np.zeros((n, 3)))


def _smoothstep(tau: np.ndarray, ramp_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic smoothstep s(tau) = 10u^3 - 15u^4 + 6u^5, u = tau / ramp_s clipped to [0, 1], with ds/dtau
    and d^2s/dtau^2 (both zero at u = 0 and u = 1); a unit step when ramp_s is 0."""
    if ramp_s <= 0.0:
        return np.ones_like(tau), np.zeros_like(tau), np.zeros_like(tau)
    u = np.clip(tau / ramp_s, 0.0, 1.0)
    inside = (tau > 0.0) & (tau < ramp_s)
    s = u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
    s1 = inside * 30.0 * u * u * (1.0 - u) ** 2 / ramp_s
    s2 = inside * 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u) / ramp_s ** 2
    return s, s1, s2
