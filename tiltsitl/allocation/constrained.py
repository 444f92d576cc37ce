"""Control allocation with the rotor limits as constraints: attitude before position.

The linear allocator (``linear.py``, eq. 35) clips each rotor on its own, so one saturated rotor
turns a feasible-looking wrench into a tumbling moment. This one solves, per control step,

    min_N  w_F^2 |F(N) - F_d|^2 + w_M^2 |M(N) - M_d|^2 + eps |N|^2      [F; M](N) = A N  (eq. 33)
    s.t.   N_l,k^2 + N_v,k^2 <= (k_f n_max^2)^2   for every working rotor k,

a convex problem over the 8 components of N (four second-order cones, one disc per rotor:
the thrust magnitude f_k = |(N_l,k, N_v,k)| = k_f n_k^2 of eq. 36). With w_M >> w_F the moment
is met first and the force gives when not everything fits; eps picks the minimum-norm solution
among equally good ones (it is what the pseudo-inverse does when nothing saturates).

Why this solver: when the pseudo-inverse answer is within the discs it *is* the optimum
(exact wrench, minimum norm), and it is returned unchanged, so an unsaturated step costs little
more than the linear allocator. Otherwise the problem is solved through its 4-dimensional dual
(one multiplier per disc, far fewer unknowns than the 8 primal ones, and only simple bounds
mu >= 0): for given mu the primal minimiser is N(mu) = (H + blockdiag(mu_k I_2))^-1 g, the dual
d(mu) is smooth and concave with gradient (|N_k|^2 - f_max^2) / 2 and Hessian -G,
G_jk = N_j . ((H + blockdiag(mu))^-1 E_k N)_j. A projected Newton iteration (Bertsekas) with an
Armijo line search along the projection arc maximises it; it converges quadratically, where a
projected-gradient or ADMM scheme would crawl along the near-null directions of H that the
weights w_M >> w_F make. Each dual evaluation is one 8x8 Cholesky solve; the step count and
the line search are capped, so the cost is bounded, and there is no warm start: the answer
depends on this step's wrench alone, so a run split into chunks (the SITL) and one long call
(the runner, the sweeps) give the same numbers bit for bit. A final scaling onto the discs
makes the limits hold even if the cap was reached.

The lower motor limit (an annulus, not convex) and the tilt range are applied afterwards by
the same per-rotor clipping as the linear allocator, and reported as saturation; the core
reports the lost wrench as requested minus applied, whichever allocator ran.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from tiltsitl.allocation.effectiveness import allocation_matrix
from tiltsitl.allocation.linear import pseudo_inverses, rotor_commands
from tiltsitl.base.airframe import Airframe
from tiltsitl.base.math3d import jit  # compiled on its own, inlined by LLVM (math3d: why)

# Bounded cost: at most MAX_ITER Newton steps of at most LINE_SEARCH + 1 dual evaluations (8x8 Cholesky
# each). Over 500 saturated wrenches of case c's size at 600 rad/s: 6.3 steps on average, 11 at most.
MAX_ITER = 30        # Newton steps at most
LINE_SEARCH = 20     # halvings of a Newton step at most
ARMIJO = 1e-4        # sufficient increase of the dual per unit of predicted increase
REL_TOL = 1e-8       # |f_k - f_max| / f_max at which an active rotor counts as on its disc
ROUNDOFF = 1e-13     # relative change of the dual below its rounding: a step that small is accepted
# eps = EPS_REL * min(w_F, w_M)^2, the minimum-norm tie-break. Smaller leaves H + eps I too ill-conditioned
# at the default weights for REL_TOL (measured: 95 % of saturated cases converged at 1e-6, all at 1e-4).
EPS_REL = 1e-4


def allocation_tables(af: Airframe) -> np.ndarray:
    """(5, 16, 6) per failure case (0 none, k = 1..4 rotor k failed): rows 0-7 the pseudo-inverse
    A_k^+ that ``linear.allocate`` reads, rows 8-15 A_k^T (the failed rotor's rows zero) for the
    constrained solve. One array, so the core hands both allocators the same table."""
    A = allocation_matrix(af)
    out = np.zeros((5, 16, 6))
    out[:, :8] = pseudo_inverses(af)
    for k in range(5):
        At = A.T.copy()
        if k > 0:
            At[2 * (k - 1): 2 * k] = 0.0
        out[k, 8:] = At
    return out


@jit
def _cholesky_solve(M, n, b, x):
    """Solve M[:n, :n] x = b (symmetric positive definite), factoring M in place (lower triangle)."""
    for j in range(n):
        s = M[j, j]
        for p in range(j):
            s -= M[j, p] * M[j, p]
        d = math.sqrt(s) if s > 0.0 else 1e-300  # a zero pivot only arises for an unused row
        M[j, j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for p in range(j):
                s -= M[i, p] * M[j, p]
            M[i, j] = s / d
    for i in range(n):
        s = b[i]
        for p in range(i):
            s -= M[i, p] * x[p]
        x[i] = s / M[i, i]
    for i in range(n - 1, -1, -1):
        s = x[i]
        for p in range(i + 1, n):
            s -= M[p, i] * x[p]
        x[i] = s / M[i, i]


@jit
def _dual(H, g, mu, f_max, failed, K, N):
    """The dual function at mu: N(mu) = (H + blockdiag(mu_k I_2))^-1 g minimises the Lagrangian
    1/2 N^T H N - g^T N + sum_k mu_k (|N_k|^2 - f_max^2) / 2, whose value there is returned.
    Leaves the Cholesky factor of H + blockdiag(mu) in K and N(mu) in N."""
    for i in range(8):
        for j in range(8):
            K[i, j] = H[i, j]
    for k in range(4):
        K[2 * k, 2 * k] += mu[k]
        K[2 * k + 1, 2 * k + 1] += mu[k]
    _cholesky_solve(K, 8, g, N)
    v = 0.0
    for i in range(8):
        v -= 0.5 * g[i] * N[i]
    for k in range(4):
        if k + 1 != failed:
            v -= 0.5 * mu[k] * f_max * f_max
    return v


@jit
def _solve_factored(L, b, x):
    """Solve (L L^T) x = b with the factor that ``_cholesky_solve`` left in L (8x8)."""
    for i in range(8):
        s = b[i]
        for p in range(i):
            s -= L[i, p] * x[p]
        x[i] = s / L[i, i]
    for i in range(7, -1, -1):
        s = x[i]
        for p in range(i + 1, 8):
            s -= L[p, i] * x[p]
        x[i] = s / L[i, i]


@jit
def solve(table, wrench, f_max, failed, w_f, w_m, eps, N, mu):
    """Fill N (8,) = [N_l1, N_v1, ..., N_l4, N_v4] minimising the weighted wrench error subject to
    |N_k| <= f_max for every working rotor (failed: 1..4, 0 none; its N_k is 0). ``table`` is one
    failure case of ``allocation_tables``; eps (> 0) the minimum-norm weight. Fills mu (4,) with
    the multipliers of the disc constraints (the KKT certificate). Returns the number of Newton
    iterations (0: the pseudo-inverse fitted, -1: the cap was reached and the result was scaled
    onto the discs)."""
    mu[:] = 0.0
    for i in range(8):  # eq. (35): the unconstrained optimum, minimum norm
        s = 0.0
        for j in range(6):
            s += table[i, j] * wrench[j]
        N[i] = s
    fits = True
    for k in range(4):
        if k + 1 != failed and N[2 * k] ** 2 + N[2 * k + 1] ** 2 > f_max * f_max:
            fits = False
    if fits:
        return 0

    # H = A^T W^2 A + eps I, g = A^T W^2 w: the normal equations of the weighted problem
    w2 = np.empty(6)
    for j in range(6):
        w2[j] = w_f * w_f if j < 3 else w_m * w_m
    H = np.empty((8, 8))
    g = np.empty(8)
    for i in range(8):
        s = 0.0
        for j in range(6):
            s += table[8 + i, j] * w2[j] * wrench[j]
        g[i] = s
        for p in range(8):
            s = 0.0
            for j in range(6):
                s += table[8 + i, j] * w2[j] * table[8 + p, j]
            H[i, p] = s + (eps if i == p else 0.0)

    trial = np.empty(4)
    K = np.empty((8, 8))
    G = np.empty((4, 4))
    grad = np.empty(4)
    step = np.zeros(4)
    pf = np.empty(4)
    y = np.empty((4, 8))
    e = np.empty(8)
    Nt = np.empty(8)
    r = np.empty(4)
    free = np.empty(4, dtype=np.int64)
    d = _dual(H, g, mu, f_max, failed, K, N)
    iters = -1
    for it in range(MAX_ITER + 1):
        # the dual's gradient: dd/dmu_k = (|N_k|^2 - f_max^2) / 2, the constraint value
        done = True
        m = 0
        for k in range(4):
            r[k] = math.sqrt(N[2 * k] ** 2 + N[2 * k + 1] ** 2)
            grad[k] = 0.5 * (r[k] * r[k] - f_max * f_max)
            if k + 1 == failed:
                continue
            if mu[k] > 0.0 and abs(r[k] - f_max) > REL_TOL * f_max or r[k] > f_max * (1.0 + REL_TOL):
                done = False
            if mu[k] > 0.0 or grad[k] > 0.0:  # else held at its bound mu_k = 0 (Bertsekas' projected Newton)
                free[m] = k
                m += 1
        if done:
            iters = it
            break
        if it == MAX_ITER:
            break
        # Newton direction on the free set: the dual's Hessian is -G, G_jk = N_j . (K^-1 E_k N)_j
        for a in range(m):
            k = free[a]
            e[:] = 0.0
            e[2 * k], e[2 * k + 1] = N[2 * k], N[2 * k + 1]
            _solve_factored(K, e, y[a])
        for a in range(m):
            j = free[a]
            pf[a] = grad[j]
            for b in range(m):
                G[a, b] = N[2 * j] * y[b, 2 * j] + N[2 * j + 1] * y[b, 2 * j + 1]
        _cholesky_solve(G, m, pf, step)
        # Armijo backtracking along the projected arc mu(s) = max(0, mu + s p): the dual is concave
        s = 1.0
        for _ in range(LINE_SEARCH):
            gain = 0.0
            for k in range(4):
                trial[k] = mu[k]
            for a in range(m):
                k = free[a]
                trial[k] = max(0.0, mu[k] + s * step[a])
                gain += grad[k] * (trial[k] - mu[k])
            d_trial = _dual(H, g, trial, f_max, failed, K, Nt)
            if d_trial >= d + ARMIJO * gain - ROUNDOFF * abs(d):
                break
            s *= 0.5
        for k in range(4):
            mu[k] = trial[k]
        for i in range(8):
            N[i] = Nt[i]
        d = d_trial
    for k in range(4):  # the limits hold whatever the iteration reached
        if k + 1 != failed and r[k] > f_max:
            s = f_max / r[k]
            N[2 * k] *= s
            N[2 * k + 1] *= s
    return iters


# forceinline set here, not left to numba: unset, it would take its first caller's (the core's stages are
# forceinline), so whether the solver is inlined would depend on who compiled it first.
@nb.njit(cache=True, nogil=True, forceinline=True)
def allocate(table, wrench, kf, n_min, n_max, tilt_min, tilt_max, failed, w_f, w_m, n_cmd, tilt_cmd):
    """The constrained counterpart of ``linear.allocate``: fill n_cmd, tilt_cmd (4,) for the body
    wrench (6,) with the disc constraints solved (``solve``) and then the lower motor and tilt
    limits clipped; returns True when any limit was active.

    Compiled on its own by numba, then inlined by LLVM (forceinline): the core's kernels (with and without
    sensors) share one numba compile of the solver, and only a kernel with the constrained allocation
    (``core._advance``'s ``work``) holds it."""
    N = np.empty(8)
    mu = np.empty(4)
    eps = EPS_REL * min(w_f, w_m) ** 2
    active = solve(table, wrench, kf * n_max * n_max, failed, w_f, w_m, eps, N, mu) != 0
    return rotor_commands(N, kf, n_min, n_max, tilt_min, tilt_max, failed, n_cmd, tilt_cmd) or active
