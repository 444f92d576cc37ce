"""The paper's baseline, whole: the same cascade (eqs. 15-16, 22-24) with integrals of the inner-loop errors
in place of the observers' estimates. One implementation of the controller contract (docs/controllers.md),
with the memory of ``eso_pd``: ``observe`` is the ESO's, run for the telemetry (the disturbance estimate
shown beside the PID, OUT.eso_force_ned_n), which the PID's wrench never reads.
"""

from __future__ import annotations

from tiltsitl.base import math3d as m3
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)
from tiltsitl.control.cascade import loops
from tiltsitl.control.eso_pd import ZERO3
from tiltsitl.control.eso_pd import observe as observe   # noqa: PLC0414 - the contract's second call
from tiltsitl.control.inner import integrate_unless_lost


@jit
def wrench(gains, model, s, body, mem, armed):
    """F_d = m (F0 + k_i,v i_v - g e3), M_d = J (M0 + k_i,w i_w), the integrals then advanced by dt times the
    errors; zero wrench when disarmed."""
    return compensated(gains, model, mem, armed, loops(gains, s, body))


@jit
def compensated(gains, model, mem, armed, cascade_terms):
    """``wrench`` from the cascade's terms (cascade.loops), which the core computes once for either built-in."""
    ref, v_e, w_e, F0, M0 = cascade_terms
    zf1, zf2, zm1, zm2, iv, iw = mem
    m_nom, J_nom, g, dt = model.m_nom, model.J_nom, model.g, model.dt
    ki_v, ki_w = gains.ki_v, gains.ki_w
    F_d = (m_nom * (F0[0] + ki_v * iv[0]), m_nom * (F0[1] + ki_v * iv[1]),
           m_nom * (F0[2] + ki_v * iv[2] - g))
    M_d = (J_nom[0] * (M0[0] + ki_w * iw[0]), J_nom[1] * (M0[1] + ki_w * iw[1]),
           J_nom[2] * (M0[2] + ki_w * iw[2]))
    iv = m3.add(iv, m3.scale(dt, v_e))
    iw = m3.add(iw, m3.scale(dt, w_e))
    if not armed:
        F_d, M_d = ZERO3, ZERO3
    return F_d, M_d, (zf1, zf2, zm1, zm2, iv, iw), ref


@jit
def integrators_without_windup(model, mem, mem_before, body, ref, F_d, M_d, F_app, M_app):
    """The integrators of this step again, from ``mem_before``, but held on an axis where the constrained
    allocation delivered less than asked in the direction they would push (conditional integration: no
    wind-up while saturated)."""
    v_e, w_e = m3.sub(ref[0], body[1]), m3.sub(ref[2], body[3])
    iv = integrate_unless_lost(mem_before[4], v_e, model.dt, F_d, F_app, True)
    iw = integrate_unless_lost(mem_before[5], w_e, model.dt, M_d, M_app, True)
    return mem[0], mem[1], mem[2], mem[3], iv, iw
