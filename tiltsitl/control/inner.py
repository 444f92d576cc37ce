"""Inner loops: the ESO (eqs. 19, 27), the PD law with its reduced dynamics (16/24 with 21/29),
the compensation (17/20, 25/28), and the baseline PID. The translational and rotational
loops are the same per-axis mathematics; one set of functions serves both.
"""

from __future__ import annotations

from tiltsitl.base import math3d as m3
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)

# |requested - applied| / |requested| above which a force or moment counts as not delivered; the
# allocation's own rounding (the constant A of eq. 33 against the exact rotor model) is ~1e-15.
WINDUP_REL = 1e-6
WINDUP_ABS = 1e-9  # N or N m: below this nothing was asked for, nothing was lost


@jit
def pd_law(kp, kd, err, ref_dot):
    """F0 = K_p e + K_d e_dot with e_dot = ref_dot - F0 (the reduced dynamics x_dot = F0 of eqs. 21/29),
    solved for F0: F0 = (I + K_d)^-1 (K_p e + K_d ref_dot) (the factor of eq. 45). Per axis, 3-tuples."""
    return ((kp[0] * err[0] + kd[0] * ref_dot[0]) / (1.0 + kd[0]),
            (kp[1] * err[1] + kd[1] * ref_dot[1]) / (1.0 + kd[1]),
            (kp[2] * err[2] + kd[2] * ref_dot[2]) / (1.0 + kd[2]))


@jit
def eso_step(z1, z2, y, known_rate, b1, b2, dt):
    """One forward-Euler step of the linear ESO of eqs. (19)/(27), per axis:
    z1' = known_rate + z2 + b1 (y - z1),  z2' = b2 (y - z1).
    ``known_rate`` is the modelled part of y_dot (B_v (m g + F) or B_w M) from the wrench actually applied."""
    e0, e1, e2 = y[0] - z1[0], y[1] - z1[1], y[2] - z1[2]
    z1n = (z1[0] + dt * (known_rate[0] + z2[0] + b1 * e0),
           z1[1] + dt * (known_rate[1] + z2[1] + b1 * e1),
           z1[2] + dt * (known_rate[2] + z2[2] + b1 * e2))
    z2n = (z2[0] + dt * b2 * e0, z2[1] + dt * b2 * e1, z2[2] + dt * b2 * e2)
    return z1n, z2n


@jit
def integrate_unless_lost(integral, err, dt, requested, applied, hold):
    """The baseline PID's integrator with conditional integration (anti-windup), per axis:
    integral + dt err, except on an axis where the allocation delivered less than requested
    and integrating would ask for still more (lost and err of one sign), so that saturation
    does not wind it up. 3-tuples; requested and applied in the integral's frame. With hold False
    it always integrates: behind the linear allocator's per-rotor clipping the lost wrench points
    anywhere, and holding on it tumbles case c at 600 rad/s (3.1 m, 100 deg against 0.28 m, 14 deg)."""
    out = m3.add(integral, m3.scale(dt, err))
    if not hold:
        return out
    lost = m3.sub(requested, applied)
    tol = WINDUP_REL * m3.norm(requested) + WINDUP_ABS
    return (integral[0] if abs(lost[0]) > tol and lost[0] * err[0] > 0.0 else out[0],
            integral[1] if abs(lost[1]) > tol and lost[1] * err[1] > 0.0 else out[1],
            integral[2] if abs(lost[2]) > tol and lost[2] * err[2] > 0.0 else out[2])
