"""The state estimator between the sensors and the controllers: a complementary filter with constant
(steady-state) gains, one step per control period (docs/control.md says why this and not an EKF).

Prediction from the IMU's increments over the control period (mean rate omega_m, mean specific force f_m):
    a = R(q o exp(dt omega_m / 2)) f_m + g e_3    (rotated at the period's mid attitude, gravity removed)
    p+ = p + dt v + dt^2 / 2 a,   v+ = v + dt a
    q+ = q o exp(dt omega_m)
Correction from the external measurement (z_p, z_q) of d steps ago, against the estimate of that same
step (the innovation of a delayed measurement, applied now; the IMU is not replayed):
    p += k1 (z_p - p_d),  v += k2 (z_p - p_d),  q = q o exp(k_att log(q_d^-1 o z_q))
with k1 = 2 zeta w dt, k2 = w^2 dt: per axis the position error obeys e'' + 2 zeta w e' + w^2 e = (the
accelerometer's error), a second-order low pass of the measurement and high pass of the IMU, crossing over
at w (EST_POS_W); the attitude error a first-order one at EST_ATT_W. The body rate is the gyroscope's.
"""

from __future__ import annotations

from tiltsitl.base import math3d as m3
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)


@jit
def predict(pos, vel, quat, gyro_frd, accel_frd, g, dt):
    """The estimate one control period on, from the IMU's mean rate and specific force over it (the
    specific force in the body at the period's mid attitude)."""
    half = m3.qmul(quat, m3.qexp(m3.scale(0.5 * dt, gyro_frd)))
    a = m3.rotate(half, accel_frd)
    a = (a[0], a[1], a[2] + g)
    pos = (pos[0] + dt * vel[0] + 0.5 * dt * dt * a[0], pos[1] + dt * vel[1] + 0.5 * dt * dt * a[1],
           pos[2] + dt * vel[2] + 0.5 * dt * dt * a[2])
    vel = m3.add(vel, m3.scale(dt, a))
    quat = m3.qnormalize(m3.qmul(quat, m3.qexp(m3.scale(dt, gyro_frd))))
    return pos, vel, quat


@jit
def correct(pos, vel, quat, innov_pos, innov_rot, k1, k2, k_att):
    """The estimate corrected by a position innovation (m, world) and an attitude one (rotation vector,
    body, rad)."""
    pos = m3.add(pos, m3.scale(k1, innov_pos))
    vel = m3.add(vel, m3.scale(k2, innov_pos))
    quat = m3.qnormalize(m3.qmul(quat, m3.qexp(m3.scale(k_att, innov_rot))))
    return pos, vel, quat


@jit
def innovations(z_pos, z_quat, est_pos, est_quat):
    """(z_p - p, log(q^-1 o z_q)): how far the measurement is from the estimate it is compared with."""
    return m3.sub(z_pos, est_pos), m3.qlog(m3.qmul(m3.qconj(est_quat), z_quat))
