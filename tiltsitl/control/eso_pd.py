"""The paper's controller, whole: the cascade's PD laws (eqs. 15-16, 22-24) compensated by the extended state
observers' disturbance estimates (eqs. 17/20, 25/28), the observers (eqs. 19, 27) fed with the wrench the
rotors were commanded to make. One implementation of the controller contract (docs/controllers.md):

    wrench(gains, model, s, body, mem, armed) -> (F_d world NED N, M_d body FRD N m, mem, ref)
    observe(gains, model, mem, body, F_app, M_app, armed) -> mem

``mem`` is (z_f1, z_f2, z_m1, z_m2, i_v, i_w) (CTRL's first columns), ``ref`` the loops' own targets
(v_d, v_d_dot, omega_d, omega_d_dot) that the telemetry row shows.
"""

from __future__ import annotations

from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)
from tiltsitl.control.cascade import loops
from tiltsitl.control.inner import eso_step

ZERO3 = (0.0, 0.0, 0.0)


@jit
def wrench(gains, model, s, body, mem, armed):
    """F_d = m (F0 - g e3 - z_f2) (eqs. 17, 20), M_d = J (M0 - z_m2) (eqs. 25, 28); zero when disarmed."""
    return compensated(gains, model, mem, armed, loops(gains, s, body))


@jit
def compensated(gains, model, mem, armed, cascade_terms):
    """``wrench`` from the cascade's terms (cascade.loops), which the core computes once for either built-in."""
    ref, _, _, F0, M0 = cascade_terms
    zf2, zm2 = mem[1], mem[3]
    m_nom, J_nom, g = model.m_nom, model.J_nom, model.g
    F_d = (m_nom * (F0[0] - zf2[0]), m_nom * (F0[1] - zf2[1]), m_nom * (F0[2] - g - zf2[2]))
    M_d = (J_nom[0] * (M0[0] - zm2[0]), J_nom[1] * (M0[1] - zm2[1]), J_nom[2] * (M0[2] - zm2[2]))
    if not armed:
        F_d, M_d = ZERO3, ZERO3
    return F_d, M_d, mem, ref


@jit
def observe(gains, model, mem, body, F_app, M_app, armed):
    """The ESOs (eqs. 19, 27) fed with the applied wrench, so that saturation does not wind them up.
    Disarmed: observers track the state with no disturbance, integrators empty."""
    v, w = body[1], body[3]
    zf1, zf2, zm1, zm2, iv, iw = mem
    if not armed:
        return v, ZERO3, w, ZERO3, ZERO3, ZERO3
    m_nom, J_nom, g, dt = model.m_nom, model.J_nom, model.g, model.dt
    zf1, zf2 = eso_step(zf1, zf2, v, (F_app[0] / m_nom, F_app[1] / m_nom, g + F_app[2] / m_nom),
                        gains.fb1, gains.fb2, dt)
    zm1, zm2 = eso_step(zm1, zm2, w, (M_app[0] / J_nom[0], M_app[1] / J_nom[1], M_app[2] / J_nom[2]),
                        gains.mb1, gains.mb2, dt)
    return zf1, zf2, zm1, zm2, iv, iw
