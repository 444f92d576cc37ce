"""The constrained allocator against independent facts: the pseudo-inverse where nothing saturates,
the KKT conditions and scipy's SLSQP where something does, the limits always, and the priority
of the moment over the force."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.optimize import minimize

from tiltsitl import core
from tiltsitl.allocation import constrained, effectiveness, linear
from tiltsitl.base import airframe
from tiltsitl.base import math3d as m3
from tiltsitl.base.layout import OUT, STATE
from tiltsitl.base.math3d import quat_from_euler
from tiltsitl.plant import dynamics

AF = airframe.load()
A = effectiveness.allocation_matrix(AF)
TABLES = constrained.allocation_tables(AF)
KF = AF.kf_n_s2
N_MAX = 600.0
F_MAX = KF * N_MAX ** 2   # 11.15 N per rotor
W_F, W_M = 1.0, 100.0     # the registry's defaults
EPS = constrained.EPS_REL * min(W_F, W_M) ** 2


def working(failed):
    keep = np.ones(8, dtype=bool)
    if failed:
        keep[2 * (failed - 1): 2 * failed] = False
    return keep


def solve(wrench, failed=0, w_f=W_F, w_m=W_M, eps=EPS, f_max=F_MAX):
    N, mu = np.empty(8), np.empty(4)
    it = constrained.solve(TABLES[failed], np.asarray(wrench, dtype=float), f_max, failed, w_f, w_m, eps, N, mu)
    return N, mu, it


def random_wrenches(seed, n, force_sd=15.0, moment_sd=2.0):
    """Body wrenches around hover (lift 22 N up, -z in FRD) with forces and moments of case c's size."""
    rng = np.random.default_rng(seed)
    F = rng.normal(0.0, force_sd, (n, 3)) + [0.0, 0.0, -22.3]
    return np.hstack([F, rng.normal(0.0, moment_sd, (n, 3))])


def magnitudes(N):
    return np.hypot(N[0::2], N[1::2])


@pytest.mark.parametrize("failed", [0, 1, 2, 3, 4])
def test_unsaturated_is_the_minimum_norm_solution(failed):
    """Within the discs the optimum is the exact, minimum-norm N (numpy's pseudo-inverse of eq. 33)."""
    keep = working(failed)
    P = np.linalg.pinv(A[:, keep])
    for w in random_wrenches(1, 50, force_sd=1.0, moment_sd=0.1):
        if magnitudes(P @ w).max() > F_MAX:
            continue
        N, mu, it = solve(w, failed)
        assert it == 0 and not mu.any()
        np.testing.assert_allclose(N[keep], P @ w, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(N[~keep], 0.0)


def test_unsaturated_commands_equal_the_linear_allocators():
    n_lin, a_lin, n_con, a_con = (np.empty(4) for _ in range(4))
    for w in random_wrenches(2, 30, force_sd=1.0, moment_sd=0.1):
        sat_l = linear.allocate(TABLES[0], w, KF, 0.0, N_MAX, -math.pi, math.pi, 0, n_lin, a_lin)
        sat_c = constrained.allocate(TABLES[0], w, KF, 0.0, N_MAX, -math.pi, math.pi, 0, W_F, W_M, n_con, a_con)
        assert not sat_l and not sat_c
        np.testing.assert_allclose(n_con, n_lin, rtol=0, atol=1e-9)
        np.testing.assert_allclose(a_con, a_lin, rtol=0, atol=1e-9)


def slsqp(w, failed, w_f, w_m, eps):
    """The same problem handed to scipy: weighted wrench error + eps |N|^2, one disc per working rotor."""
    keep = working(failed)
    Ak = A[:, keep]
    W2 = np.array([w_f ** 2] * 3 + [w_m ** 2] * 3)
    cons = []
    for a in range(keep.sum() // 2):
        def c(x, a=a):
            return F_MAX ** 2 - x[2 * a] ** 2 - x[2 * a + 1] ** 2

        def jac(x, a=a):
            j = np.zeros_like(x)
            j[2 * a], j[2 * a + 1] = -2.0 * x[2 * a], -2.0 * x[2 * a + 1]
            return j
        cons.append({"type": "ineq", "fun": c, "jac": jac})
    res = minimize(lambda x: float(np.sum(W2 * (Ak @ x - w) ** 2) + eps * x @ x), np.zeros(keep.sum()),
                   jac=lambda x: 2.0 * Ak.T @ (W2 * (Ak @ x - w)) + 2.0 * eps * x,
                   constraints=cons, method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
    return res.x


@pytest.mark.parametrize("failed", [0, 1, 3])
def test_saturated_matches_slsqp(failed):
    """A well-conditioned weighting (w_M / w_F = 10, eps = 1e-2), on which SLSQP converges reliably."""
    keep = working(failed)
    compared = 0
    for w in random_wrenches(3 + failed, 15):
        N, mu, it = solve(w, failed, 1.0, 10.0, 1e-2)
        if it == 0:
            continue
        assert it > 0  # converged within MAX_ITER
        np.testing.assert_allclose(N[keep], slsqp(w, failed, 1.0, 10.0, 1e-2), rtol=0, atol=1e-5)
        compared += 1
    assert compared >= 10


@pytest.mark.parametrize("failed", [0, 2, 4])
def test_saturated_satisfies_kkt_at_the_default_weights(failed):
    """Stationarity H N - g + sum mu_k E_k N = 0, mu >= 0, |N_k| <= f_max, mu_k (f_max - |N_k|) = 0,
    with H, g written from A and the weights here (not the solver's)."""
    keep = working(failed)
    Ak = A.copy()
    Ak[:, ~keep] = 0.0
    W2 = np.diag([W_F ** 2] * 3 + [W_M ** 2] * 3)
    H = Ak.T @ W2 @ Ak + EPS * np.eye(8)
    active = 0
    for w in random_wrenches(10 + failed, 200):
        N, mu, it = solve(w, failed)
        if it == 0:
            continue
        assert 0 < it <= constrained.MAX_ITER
        g = Ak.T @ W2 @ w
        stationarity = H @ N - g + np.repeat(mu, 2) * N
        assert np.abs(stationarity).max() <= 1e-6 * np.abs(g).max()
        r = magnitudes(N)
        assert (mu >= 0.0).all() and (r <= F_MAX * (1 + 1e-12)).all()
        assert np.abs(mu * (F_MAX - r)).max() <= 1e-7 * F_MAX * max(mu.max(), 1.0)
        assert not N[~keep].any() and (failed == 0 or mu[failed - 1] == 0.0)
        active += 1
    assert active >= 100


def test_the_limits_hold_for_any_wrench():
    """Huge, tiny and random wrenches, every failure case: no rotor leaves its disc, no command its range."""
    rng = np.random.default_rng(5)
    wrenches = np.vstack([random_wrenches(6, 100, force_sd=100.0, moment_sd=30.0), rng.normal(0, 1e4, (20, 6)),
                          np.zeros((1, 6)), [[0, 0, -1e6, 0, 0, 0]], [[0, 0, 0, 1e3, -1e3, 1e3]]])
    n, a = np.empty(4), np.empty(4)
    for failed in range(5):
        for w in wrenches:
            N, _, it = solve(w, failed)
            assert it >= -1 and (magnitudes(N) <= F_MAX * (1 + 1e-12)).all()
            constrained.allocate(TABLES[failed], w, KF, 0.0, N_MAX, -math.pi, math.pi, failed, W_F, W_M, n, a)
            assert (n <= N_MAX * (1 + 1e-12)).all() and (n >= 0).all() and (failed == 0 or n[failed - 1] == 0)


def applied(n, tilt):
    """The wrench the rotors make (the plant's own model, not the allocation matrix)."""
    row = core.parameter_row(AF)
    F, M = dynamics.rotor_wrench(row, n, tilt)
    return np.array(F), np.array(M)


def test_attitude_before_position():
    """Lift beyond what the rotors can give (3x hover) with case c's moments: the constrained allocator
    meets the moment and lets the force give; per-rotor clipping loses both."""
    w = np.array([4.0, -3.0, -3 * 22.3, 0.6, 0.8, 0.9])
    n, a = np.empty(4), np.empty(4)
    assert constrained.allocate(TABLES[0], w, KF, 0.0, N_MAX, -math.pi, math.pi, 0, W_F, W_M, n, a)
    F, M = applied(n, a)
    lost_F, lost_M = np.linalg.norm(w[:3] - F), np.linalg.norm(w[3:] - M)
    assert lost_F > 20.0              # about 22 N of lift cannot be had
    assert lost_M < 1e-3 * lost_F     # the moment is kept (weights 100:1 -> ~1e-4)
    assert lost_M < 0.01 * np.linalg.norm(w[3:])  # under 1 % of the moment asked for
    linear.allocate(TABLES[0], w, KF, 0.0, N_MAX, -math.pi, math.pi, 0, n, a)
    _, M_lin = applied(n, a)
    assert np.linalg.norm(w[3:] - M_lin) > 100 * lost_M


def test_equal_weights_trade_moment_for_force():
    """The weights are what sets the priority: at w_M = w_F the same wrench keeps more force, loses moment."""
    w = np.array([4.0, -3.0, -3 * 22.3, 0.6, 0.8, 0.9])
    losses = []
    for w_m in (100.0, 1.0):
        N, _, it = solve(w, 0, 1.0, w_m, constrained.EPS_REL)
        assert it > 0
        losses.append((np.linalg.norm(A[:3] @ N - w[:3]), np.linalg.norm(A[3:] @ N - w[3:])))
    (F100, M100), (F1, M1) = losses
    assert M1 > 10 * M100 and F1 < F100


def test_deterministic_and_history_free():
    """No warm start: the same wrench gives the same bits whatever came before."""
    w = random_wrenches(7, 3)
    first = solve(w[0])[0]
    solve(w[1])
    solve(w[2])
    np.testing.assert_array_equal(solve(w[0])[0], first)


def test_three_rotors_leave_no_freedom_and_idle_the_opposite_rotor():
    """Why the constrained allocation cannot rescue three rotors with servo lag: without rotor 1 the
    map is square and invertible (six inputs, six wrench components), so the hover wrench has one
    answer, and in it rotor 3 (opposite the failed one) makes no force at all; its tilt then follows
    the sign of whatever small force the loops ask of it, faster than a lagging servo turns."""
    keep = working(1)
    A3 = A[:, keep]
    assert A3.shape == (6, 6) and np.linalg.matrix_rank(A3) == 6
    hover = np.array([0.0, 0.0, -AF.mass_kg * AF.gravity_m_s2, 0.0, 0.0, 0.0])
    N3 = np.linalg.solve(A3, hover)
    N, _, it = solve(hover, failed=1, f_max=KF * 1300.0 ** 2)
    assert it == 0
    np.testing.assert_allclose(N[keep], N3, atol=1e-9)
    assert np.hypot(N[4], N[5]) < 1e-9                    # rotor 3: no thrust
    assert np.hypot(N[2], N[3]) == pytest.approx(np.hypot(N[6], N[7]), rel=1e-9)  # 2 and 4 share the weight


@pytest.mark.parametrize("alloc", [0, 1])
def test_three_rotors_with_20_ms_servo_lag_tumble_with_either_allocator(alloc):
    """Measured: hovering level at 2.5 m on four rotors with SIM_SRV_TC = 20 ms, rotor 1 fails; with either
    allocator the attitude passes 10 deg within 0.45 s and the vehicle turns over (about 180 deg)."""
    fleet = core.Fleet.create(AF, {"CTL_ALLOC": alloc, "SIM_SRV_TC": 0.02}, pos_ned_m=(0.0, 0.0, -2.5))
    sp = core.hold_setpoint((0.0, 0.0, -2.5))
    fleet.advance(3.0, sp)
    assert abs(fleet.x[0, STATE["quat"]][0]) > np.cos(np.radians(0.05))  # level on four rotors
    fleet.row[0, core.ROW["SIM_MOT_FAIL"]] = 1
    q = fleet.advance(2.0, sp, log_hz=200.0)[0][:, OUT["quat"]]
    att_deg = np.degrees(2.0 * np.arccos(np.clip(np.abs(q[:, 0]), 0.0, 1.0)))
    assert att_deg.max() > 90.0
    assert np.argmax(att_deg > 10.0) / 200.0 < 1.0


def test_in_flight_the_lost_wrench_is_reported_and_is_force():
    """Case c's first second at 600 rad/s, every control step logged. Measured: with CTL_ALLOC = 1 the
    saturated steps lose up to 42 N of force but at most 0.008 N m (0.6 % of the moment asked for);
    per-rotor clipping loses up to 5.8 N m (185 %). Unsaturated steps lose nothing but rounding."""
    af600 = dataclasses.replace(AF, motor_max_rad_s=N_MAX)
    sp = core.hold_setpoint((0.0, 0.0, -3.0), quat_from_euler(*np.radians([10.0, 15.0, 20.0])))
    lost_moment = {}
    for alloc in (0, 1):
        log = core.Fleet.create(af600, {"CTL_ALLOC": alloc, "SIM_DIST_TYPE": 1}).advance(1.0, sp, log_hz=1000.0)[0]
        sat = log[:, OUT.saturated] == 1.0
        lost_F = np.linalg.norm(log[:, OUT["lost_force_frd_n"]], axis=1)
        lost_M = np.linalg.norm(log[:, OUT["lost_moment_frd_nm"]], axis=1)
        asked_M = np.linalg.norm(log[:, OUT["cmd_moment_frd_nm"]], axis=1)
        assert sat.sum() > 100 and lost_F[sat].max() > 10.0
        assert lost_F[~sat].max(initial=0.0) < 1e-9 and lost_M[~sat].max(initial=0.0) < 1e-9
        lost_moment[alloc] = (lost_M[sat] / asked_M[sat]).max()
    assert lost_moment[1] < 0.01
    assert lost_moment[0] > 100 * lost_moment[1]


def three_rotor_hover_thrusts(roll_deg, pitch_deg):
    """Thrust of rotors 2, 3, 4 (N) hovering on three at this attitude: the square map solved for the
    body-frame weight, R(q)^T [0, 0, -m g] (numpy's solve, not the allocators)."""
    keep = working(1)
    q = quat_from_euler(math.radians(roll_deg), math.radians(pitch_deg), 0.0)
    F = np.array(m3.rotate_inv(q, (0.0, 0.0, -AF.mass_kg * AF.gravity_m_s2)))
    return magnitudes(np.linalg.solve(A[:, keep], np.concatenate([F, np.zeros(3)])))


def test_a_tilted_hover_loads_the_idle_rotor():
    assert three_rotor_hover_thrusts(0.0, 0.0)[1] < 1e-9
    assert three_rotor_hover_thrusts(7.0, 7.0)[1] == pytest.approx(4.38, abs=0.01)
    f = three_rotor_hover_thrusts(14.0, 14.0)                # all three share the weight
    assert f.max() - f.min() < 0.3 and f.min() > 8.0


@pytest.mark.parametrize("alloc", [0, 1])
@pytest.mark.parametrize("dist", [0, 1])
def test_three_rotors_with_20_ms_servo_lag_fly_a_tilted_hover(alloc, dist):
    """Measured: the same failure with the attitude target at roll 7, pitch 7 deg, where rotor 3 carries
    4.4 N at a steady tilt: the transient stays under 1 mm and 1.3 deg (2.5 mm and 2.2 deg under case c's
    disturbance, eqs. 55-56), and after 5 s under 0.1 mm and 0.01 deg (1.5 mm and 0.65 deg disturbed)."""
    qd = quat_from_euler(math.radians(7.0), math.radians(7.0), 0.0)
    fleet = core.Fleet.create(AF, {"CTL_ALLOC": alloc, "SIM_SRV_TC": 0.02, "SIM_DIST_TYPE": dist},
                              pos_ned_m=(0.0, 0.0, -2.5), quat=qd)
    sp = core.hold_setpoint((0.0, 0.0, -2.5), qd)
    fleet.advance(3.0, sp)
    fleet.row[0, core.ROW["SIM_MOT_FAIL"]] = 1
    log = fleet.advance(10.0, sp, log_hz=100.0)[0]
    pos_m = np.linalg.norm(log[:, OUT["pos_ned_m"]] - [0.0, 0.0, -2.5], axis=1)
    att_deg = np.degrees(2.0 * np.arccos(np.clip(np.abs(log[:, OUT["quat"]] @ np.array(qd)), 0.0, 1.0)))
    late = np.arange(len(log)) >= 500
    assert log[1:, OUT["motor_rad_s"]][:, 0].max() == 0.0               # rotor 1 is out (row 0: before it failed)
    assert log[late][:, OUT["motor_rad_s"]][:, 2].min() > 300.0         # rotor 3 carries thrust
    assert pos_m.max() < (0.003 if dist else 0.001) and att_deg.max() < (2.5 if dist else 1.3)
    assert pos_m[late].max() < (0.002 if dist else 1e-4) and att_deg[late].max() < (0.7 if dist else 0.01)


@pytest.mark.parametrize("name, run, identical", [("case_d", "j150", True), ("case_c", "eso", True),
                                                  ("gain_k", "k8", False)])
def test_the_default_allocation_flies_the_paper_bit_for_bit_where_nothing_saturates(name, run, identical):
    """CTL_ALLOC = 1 (the default) against 0 over a mission's first 2 s, every control step: the same bits
    where the pseudo-inverse fits (the core solves the cone program only on a saturated step); gain_k's
    k = 8 saturates its climb at 1300 rad/s, and there the two differ."""
    from tiltsitl import runner
    from tiltsitl.base.params import BY_NAME
    from tiltsitl.reference import mission

    assert BY_NAME["CTL_ALLOC"].default == 1
    m = mission.load(f"mission/{name}.toml")
    r = m.select([run])[0]
    logs = []
    for alloc in (0, 1):
        fleet = core.Fleet.create(m.airframe, {**r.params, "CTL_ALLOC": alloc}, pos_ned_m=r.initial.pos_ned_m,
                                  quat=r.initial.quat)
        sp = runner.reference_table(r, 1000.0)
        logs.append(fleet.advance(2.0, sp, sp_t0=0.0, sp_dt=1e-3, log_hz=1000.0)[0])
    assert bool(np.array_equal(logs[0], logs[1], equal_nan=True)) is identical
    assert bool(logs[0][:, OUT.saturated].any()) is (not identical)
