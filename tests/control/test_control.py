"""The controller and observers against the paper's closed-loop analysis (eqs. 39-45) and closed forms."""

import math

import numpy as np
import pytest
import scipy.linalg

from tiltsitl import core
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import CTRL, OUT, SETPOINT, STATE
from tiltsitl.control import stability

AF = airframe.load()
B1, B2 = 300.0, 30000.0
A_O = np.array([[0.0, 1.0], [0.0, 0.0]])        # eq. (40), one axis
L_O = np.array([[B1], [B2]])
C_O = np.array([[1.0, 0.0]])


def rate_velocity_setpoint():
    """Velocity mode (v_d = 0) and rate mode (omega_d = 0): only the inner loops act (eq. 45)."""
    s = core.hold_setpoint((0, 0, -3))
    s[SETPOINT["pos_mode"]] = 1
    s[SETPOINT["att_mode"]] = 1
    return s


def test_observer_error_decays_as_eq39_predicts():
    """A constant disturbance force appears at t = 0; the ESO estimate error follows e_o(t) = expm((A - LC) t) e_o(0)."""
    rate = 20000.0
    d_force = np.array([3.0, -2.0, 4.0])   # N, world
    f = core.Fleet.create(AF, {"SIM_DIST_TYPE": 2, "SIM_DIST_FX": d_force[0], "SIM_DIST_FY": d_force[1],
                               "SIM_DIST_FZ": d_force[2], "CTL_RATE_HZ": rate}, pos_ned_m=(0, 0, -3))
    assert np.all(f.c[0, CTRL["eso_f_z2"]] == 0.0)  # the observer starts knowing nothing of d
    sp = core.hold_setpoint((0, 0, -3))
    log = f.advance(0.1, sp, log_hz=rate)[0]
    t = log[:, OUT["time_s"]][:, 0]
    est = log[:, OUT["eso_force_ned_n"]] / AF.mass_kg        # xi_hat_2, m/s^2
    d = d_force / AF.mass_kg
    for ti in (0.005, 0.01, 0.02, 0.04):
        k = int(round(ti * rate))
        e_pred = scipy.linalg.expm((A_O - L_O @ C_O) * t[k]) @ np.array([0.0, 1.0])   # per unit disturbance
        np.testing.assert_allclose(d - est[k], d * e_pred[1], atol=0.01 * np.abs(d).max())
    assert np.all(np.abs(d - est[-1]) < 1e-4 * np.abs(d).max())


def test_inner_loop_eigenvalues_match_eq45():
    """Finite-difference Jacobian of one control period of the real core (velocity and rate loops with their ESOs):
    its eigenvalues, mapped to continuous time, are those of A_cl in eq. (45): -(1 + k_d)^-1 k_p and eig(A - LC)."""
    rate = 20000.0
    dt = 1.0 / rate
    sp = rate_velocity_setpoint()
    base = core.Fleet.create(AF, {"CTL_RATE_HZ": rate}, pos_ned_m=(0, 0, -3))
    hov = core.Fleet.create(AF, {"CTL_RATE_HZ": rate}, pos_ned_m=(0, 0, -3))
    hov.advance(0.5, sp)                      # settle to the equilibrium (motors at hover)
    x0, c0 = hov.x[0].copy(), hov.c[0].copy()
    idx = ([STATE["vel_ned_m_s"].start + i for i in range(3)] + [STATE["omega_frd_rad_s"].start + i for i in range(3)])
    cidx = list(range(CTRL["eso_f_z1"].start, CTRL["eso_m_z2"].stop))
    def step(z):
        base.x[0], base.c[0], base.t = x0, c0, 0.0
        base.x[0, idx], base.c[0, cidx] = z[:6], z[6:]
        base.advance(dt, sp)
        return np.concatenate([base.x[0, idx], base.c[0, cidx]])
    z0 = np.concatenate([x0[idx], c0[cidx]])
    f0 = step(z0)
    np.testing.assert_allclose(f0, z0, atol=1e-9)  # an equilibrium
    eps = 1e-6
    Jm = np.column_stack([(step(z0 + eps * e) - step(z0 - eps * e)) / (2 * eps) for e in np.eye(len(z0))])
    s_sim = np.log(np.linalg.eigvals(Jm).astype(complex)) / dt
    kp, kd = 8.0, 0.8
    A_cl = np.block([[np.array([[-kp / (1 + kd)]]), np.array([[0.0, 1.0 / (1 + kd)]])],
                     [np.zeros((2, 1)), A_O - L_O @ C_O]])                       # eq. (45), one axis
    s_paper = np.tile(np.linalg.eigvals(A_cl), 6)
    key = lambda s: np.lexsort((np.round(s.imag, 3), np.round(s.real, 0)))
    np.testing.assert_allclose(s_sim[key(s_sim)], s_paper[key(s_paper)], rtol=0.02)


@pytest.mark.parametrize("j_scale, expect", [(1.0, 100.0), (0.5, 200.0)])
def test_minimum_control_rate(j_scale, expect):
    """docs/control.md: the observer needs more than beta2/beta1 = 100 Hz, over 200 Hz with J = 0.5 nominal."""
    row = core.parameter_row(AF, {"SIM_J_SCALE": j_scale})
    need = max(stability.minimum_stable_rate_hz(a) for a in stability.axis_loops(row).values())
    assert expect <= need < 1.05 * expect


def test_stability_check_refuses_with_reason():
    row = core.parameter_row(AF, {"CTL_RATE_HZ": 90})
    with pytest.raises(ValueError, match=r"CTL_RATE_HZ = 90 Hz.*unstable.*above 10\d Hz"):
        stability.check(row)
    stability.check(core.parameter_row(AF))


@pytest.mark.parametrize("rate, diverges", [(170.0, True), (260.0, False)])
def test_linear_stability_model_predicts_the_core(rate, diverges):
    """The real vehicle with J = 0.5 nominal blows up below the predicted rate (~202 Hz) and holds above it."""
    f = core.Fleet.create(AF, {"SIM_J_SCALE": 0.5, "CTL_RATE_HZ": rate}, pos_ned_m=(0, 0, -3),
                          quat=m3.quat_from_euler(0.02, 0.0, 0.0))
    f.advance(3.0, core.hold_setpoint((0, 0, -3)))
    q = f.x[0, STATE["quat"]]
    err = float(m3.attitude_error_rad(q, [1, 0, 0, 0])) if np.all(np.isfinite(q)) else math.inf
    rates = np.abs(f.x[0, STATE["omega_frd_rad_s"]])
    blown = not np.all(np.isfinite(rates)) or rates.max() > 1.0 or err > 0.01
    assert blown == diverges


def test_attitude_step_converges_without_flip():
    """Eq. (23) with the corrected sign: a 10 degree roll step converges monotonically (as printed it flips by 180)."""
    f = core.Fleet.create(AF, {}, pos_ned_m=(0, 0, -3))
    f.advance(0.5, core.hold_setpoint((0, 0, -3)))
    q_d = m3.quat_from_euler(math.radians(10), 0, 0)
    log = f.advance(4.0, core.hold_setpoint((0, 0, -3), q_d), log_hz=100.0)[0]
    err = np.degrees(m3.attitude_error_rad(log[:, OUT["quat"]], q_d))
    assert err.max() <= 10.0 + 1e-6
    assert err[-1] < 0.05
    assert np.all(np.diff(err) < 1e-3)


def test_disturbance_is_rejected_by_eso_but_not_pid():
    """Case c's disturbances (eqs. 55-56): the ESO-PD holds position to millimetres; the PID visibly does not."""
    errs = {}
    for ctl in (0, 1):
        f = core.Fleet.create(AF, {"SIM_DIST_TYPE": 1, "CTL_TYPE": ctl}, pos_ned_m=(0, 0, -3))
        log = f.advance(12.0, core.hold_setpoint((0, 0, -3)), log_hz=50.0)[0]
        late = log[:, OUT["time_s"]][:, 0] > 5.0
        errs[ctl] = np.abs(log[late][:, OUT["pos_ned_m"]] - [0, 0, -3]).max()
    assert errs[0] < 0.005
    assert errs[1] > 5 * errs[0]


def test_eso_estimate_matches_true_disturbance():
    f = core.Fleet.create(AF, {"SIM_DIST_TYPE": 1}, pos_ned_m=(0, 0, -3))
    log = f.advance(10.0, core.hold_setpoint((0, 0, -3)), log_hz=50.0)[0]
    late = log[:, OUT["time_s"]][:, 0] > 3.0
    np.testing.assert_allclose(log[late][:, OUT["eso_force_ned_n"]], log[late][:, OUT["dist_force_ned_n"]],
                               atol=0.05 * AF.mass_kg)
    np.testing.assert_allclose(log[late][:, OUT["eso_moment_frd_nm"]], log[late][:, OUT["dist_moment_frd_nm"]],
                               atol=0.01)
