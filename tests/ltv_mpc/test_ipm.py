"""The interior point (``ipm``) and the ADMM-then-interior-point hybrid (``osqp_ipm``).

The interior point is checked against the optimality conditions and against Clarabel on random
convex QPs and on the MPC's own QP; the hybrid against OSQP where OSQP meets its budget.
"""

from __future__ import annotations

from dataclasses import replace

import clarabel
import numpy as np
import pytest
import scipy.sparse as sp

from ltv_mpc import MPC, ConfigError, SolveStatus
from ltv_mpc.solvers import ipm_kernels as kern
from ltv_mpc.solvers.ipm_ import IPM_DEFAULTS, HybridBackend, KktStructure, minimum_degree

THETA = np.array([-0.67, -0.33, 0.0])
X0 = np.array([4.0, 2.0, 5.0, 0, 0, 0, 0, 0, 0])


def random_qp(rng, n=30, m_eq=8, m_in=40):
    """A strictly convex QP with equalities and two-sided, one-sided and free-sided rows,
    feasible by construction (the bounds hold at a random point)."""
    M = rng.standard_normal((n, n))
    P = sp.csc_matrix(np.triu(M @ M.T / n + 0.1 * np.eye(n)))
    E = sp.random(m_eq, n, density=0.3, random_state=rng) + sp.eye(m_eq, n)
    G = sp.random(m_in, n, density=0.2, random_state=rng) + sp.eye(m_in, n)
    A = sp.vstack([E, G]).tocsc()
    z = rng.standard_normal(n)
    az = A @ z
    lo = np.concatenate([az[:m_eq], az[m_eq:] - rng.uniform(0.0, 1.0, m_in)])
    hi = np.concatenate([az[:m_eq], az[m_eq:] + rng.uniform(0.0, 1.0, m_in)])
    lo[m_eq::3] = -np.inf  # some rows bounded above only
    hi[m_eq + 1::3] = np.inf  # some below only
    q = 5.0 * rng.standard_normal(n)  # pushes the optimum onto the bounds
    eq = np.zeros(m_eq + m_in, dtype=bool)
    eq[:m_eq] = True
    return P, q, A, lo, hi, eq


def solve_structure(P, q, A, lo, hi, eq, eps=1e-8, max_iter=60, start=None, s=None,
                    eps_inf=IPM_DEFAULTS["eps_infeasible"]):
    """The kernel's solve; ``start=(x0, y0)``: warm from there (the default warm settings)."""
    s = KktStructure(P, A, eq) if s is None else s
    x, y = np.zeros(P.shape[0]), np.zeros(A.shape[0])
    y_warm = np.zeros(A.shape[0])
    if start is not None:
        x[:], y_warm[:] = start
    status, it = s.kernel()(P.data, A.data, q, np.maximum(lo, -1e30), np.minimum(hi, 1e30), x,
                            y, max_iter, eps, 1e-9, 1.0, 10.0, False, np.zeros(0), 0.0,
                            start is not None, y_warm, IPM_DEFAULTS["warm_slack_floor"],
                            IPM_DEFAULTS["warm_dual_floor"], IPM_DEFAULTS["warm_mu"],
                            np.zeros(1), eps_inf)
    return status, it, x, y


def clarabel_objective(P, q, A, lo, hi, eq):
    """The optimal value by Clarabel: the equalities as a zero cone, the finite sides as
    non-negative cones."""
    Aeq, Ain = A[eq], A[~eq]
    up, dn = np.isfinite(hi[~eq]), np.isfinite(lo[~eq])
    Ac = sp.vstack([Aeq, Ain[up], -Ain[dn]]).tocsc()
    b = np.concatenate([lo[eq], hi[~eq][up], -lo[~eq][dn]])
    cones = [clarabel.ZeroConeT(int(eq.sum())), clarabel.NonnegativeConeT(int(up.sum() + dn.sum()))]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(sp.csc_matrix(P), q, Ac, b, cones, settings).solve()
    return sol.obj_val


@pytest.mark.parametrize("seed", range(6))
def test_interior_point_meets_the_optimality_conditions_of_random_qps(seed):
    rng = np.random.default_rng(seed)
    P, q, A, lo, hi, eq = random_qp(rng)
    status, _, x, y = solve_structure(P, q, A, lo, hi, eq)
    assert status == kern.SOLVED
    Pf = (P + P.T - sp.diags(P.diagonal())).toarray()
    ax = A @ x
    # primal feasibility, stationarity, dual signs (OSQP's convention) and complementarity
    assert np.all(ax >= lo - 1e-7) and np.all(ax <= hi + 1e-7)
    assert np.max(np.abs(Pf @ x + q + A.T @ y)) < 1e-6 * (1 + np.max(np.abs(q)))
    assert np.all(y[~eq][~np.isfinite(hi[~eq])] <= 1e-7)  # no upper bound: y <= 0
    assert np.all(y[~eq][~np.isfinite(lo[~eq])] >= -1e-7)
    gap_u = np.where(y > 0, y * (hi - ax), 0.0)
    gap_l = np.where(y < 0, -y * (ax - lo), 0.0)
    assert np.max(gap_u[~eq]) < 1e-6 and np.max(gap_l[~eq]) < 1e-6
    assert 0.5 * x @ Pf @ x + q @ x == pytest.approx(
        clarabel_objective(P, q, A, lo, hi, eq), rel=1e-6, abs=1e-6)


def interior_cone_point(rng, kc):
    """A random point strictly inside the second-order cone of dimension ``kc``."""
    u = rng.standard_normal(kc)
    u[0] = np.linalg.norm(u[1:]) * (1.0 + rng.uniform(0.05, 2.0))
    return u


@pytest.mark.parametrize("seed", range(5))
def test_the_nesterov_todd_point_scales_the_cone_pair_onto_one_point(seed):
    """``W lam = W^{-1} s = nu`` with ``W`` symmetric and ``W^{-1}`` its inverse; the scaled
    point keeps the complementarity (``nu^T nu = s^T lam``); the arrow solve inverts the
    Jordan product; the step to the boundary stops where the cone's determinant vanishes."""
    rng = np.random.default_rng(seed)
    kc = 10
    s, lam = interior_cone_point(rng, kc), interior_cone_point(rng, kc)
    W, Winv, nu = np.zeros((kc, kc)), np.zeros((kc, kc)), np.zeros(kc)
    kern._nt_scaling.py_func(s, lam, W, Winv, nu)
    assert np.allclose(W, W.T) and np.allclose(W @ Winv, np.eye(kc), atol=1e-10)
    assert np.allclose(W @ lam, nu) and np.allclose(Winv @ s, nu)
    assert nu @ nu == pytest.approx(s @ lam, rel=1e-12)
    r, d, back = rng.standard_normal(kc), np.zeros(kc), np.zeros(kc)
    kern._arrow_solve.py_func(nu, r, d)
    kern._jordan.py_func(nu, d, back)
    assert np.allclose(back, r, atol=1e-10)
    step = -3.0 * interior_cone_point(rng, kc)  # leaves the cone
    a = kern._cone_step.py_func(s, step, 1.0e6)
    assert 0.0 < a < 1.0e6
    assert kern._cone_det.py_func(s + a * step) == pytest.approx(0.0, abs=1e-9 * (s @ s))
    assert kern._cone_det.py_func(s + 0.99 * a * step) > 0.0 and (s + 0.99 * a * step)[0] > 0
    inward = interior_cone_point(rng, kc)  # stays inside for every step length
    assert kern._cone_step.py_func(s, inward, 1.0e6) == 1.0e6


def ellipsoid_qp(rng, n=24, m_eq=5, m_in=20, slack=True):
    """A random QP (as :func:`random_qp`) with one constraint more, ``||L^T (z[cols] - c)|| <=
    alpha + z[s]`` (``z[s] >= 0`` priced by ``q[s]``; without ``slack``, ``<= alpha``): the
    centre ``c`` at a point meeting the rows (feasible without the slack too), ``alpha`` half
    the distance of the rows-only optimum (the cone binds)."""
    P, q, A, lo, hi, eq = random_qp(rng, n=n, m_eq=m_eq, m_in=m_in)
    cols = np.arange(n - 7, n - 1)
    s_col = n - 1 if slack else -1
    M = rng.standard_normal((cols.size, cols.size))
    L = np.linalg.cholesky(M @ M.T + np.eye(cols.size))
    status, _, z, _ = solve_structure(sp.identity(n, format="csc"), np.zeros(n), A, lo, hi, eq)
    assert status == kern.SOLVED
    status, _, x_free, _ = solve_structure(P, q, A, lo, hi, eq)
    assert status == kern.SOLVED
    c = z[cols]
    alpha = 0.5 * float(np.linalg.norm(L.T @ (x_free[cols] - c)))
    if slack:  # z[s] >= 0, and a price on it
        A = sp.vstack([A, sp.csc_matrix(([1.0], ([0], [s_col])), shape=(1, n))]).tocsc()
        lo, hi = np.append(lo, 0.0), np.append(hi, np.inf)
        eq = np.append(eq, False)
        q = q.copy()
        q[s_col] = 3.0
    return P, q, A, lo, hi, eq, cols, s_col, L, c, alpha


def clarabel_with_cone(P, q, A, lo, hi, eq, cols, s_col, L, c, alpha):
    """Clarabel's solution with the terminal constraint as its second-order cone."""
    n = P.shape[0]
    Aeq, Ain = A[eq], A[~eq]
    up, dn = np.isfinite(hi[~eq]), np.isfinite(lo[~eq])
    G = np.zeros((cols.size + 1, n))  # s = b - G z = (alpha + z[s], L^T (z[cols] - c))
    if s_col >= 0:
        G[0, s_col] = -1.0
    G[1:, cols] = -L.T
    Ac = sp.vstack([Aeq, Ain[up], -Ain[dn], sp.csc_matrix(G)]).tocsc()
    b = np.concatenate([lo[eq], hi[~eq][up], -lo[~eq][dn], [alpha], -L.T @ c])
    cones = [clarabel.ZeroConeT(int(eq.sum())),
             clarabel.NonnegativeConeT(int(up.sum() + dn.sum())),
             clarabel.SecondOrderConeT(cols.size + 1)]
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    sol = clarabel.DefaultSolver(sp.csc_matrix(P), q, Ac, b, cones, settings).solve()
    assert str(sol.status) == "Solved"
    return np.array(sol.x), sol.obj_val


@pytest.mark.parametrize("slack", [True, False])
@pytest.mark.parametrize("seed", range(4))
def test_the_terminal_cone_is_solved_exactly_as_clarabels_second_order_cone(seed, slack):
    """With the ellipsoid as its cone (Nesterov-Todd scaled), the interior point finds
    Clarabel's optimum, the cone binding. With the slack (as the MPC's QP has it), warm from
    that solution and its cone multiplier, a QP whose centre moved is solved again in fewer
    iterations than cold; without it, only the optimum is checked (the warm start was seen
    to take more iterations than cold there)."""
    rng = np.random.default_rng(40 + seed)
    P, q, A, lo, hi, eq, cols, s_col, L, c, alpha = ellipsoid_qp(rng, slack=slack)
    s = KktStructure(P, A, eq, ellipsoid=(cols, s_col, L))
    lam = np.zeros(cols.size + 1)

    def solve(c, start=None):
        x, y, y_warm = np.zeros(P.shape[0]), np.zeros(A.shape[0]), np.zeros(A.shape[0])
        if start is not None:
            x[:], y_warm[:] = start
        status, it = s.kernel()(P.data, A.data, q, np.maximum(lo, -1e30), np.minimum(hi, 1e30),
                                x, y, 80, 1e-8, 1e-9, 1.0, 10.0, True, c, alpha,
                                start is not None, y_warm, IPM_DEFAULTS["warm_slack_floor"],
                                IPM_DEFAULTS["warm_dual_floor"], IPM_DEFAULTS["warm_mu"], lam,
                                IPM_DEFAULTS["eps_infeasible"])
        return status, it, x, y

    status, _, x, y = solve(c)
    assert status == kern.SOLVED
    x_ref, value = clarabel_with_cone(P, q, A, lo, hi, eq, cols, s_col, L, c, alpha)
    Pf = (P + P.T - sp.diags(P.diagonal())).toarray()
    assert 0.5 * x @ Pf @ x + q @ x == pytest.approx(value, rel=1e-6, abs=1e-6)
    assert np.max(np.abs(x - x_ref)) < 1e-4 * (1 + np.abs(x_ref).max())
    radius = alpha + (x[s_col] if slack else 0.0)
    w = np.linalg.norm(L.T @ (x[cols] - c))
    assert w <= radius + 1e-7 and w == pytest.approx(radius, abs=1e-5)  # binding, and kept
    assert lam[0] > np.linalg.norm(lam[1:]) > 0  # the multiplier: inside its cone, not zero
    lam_first = lam.copy()
    c2 = c + 0.02 * rng.standard_normal(c.size)
    status_c, it_cold, x_cold, _ = solve(c2)
    lam[:] = lam_first
    status_w, it_warm, x_warm, _ = solve(c2, start=(x, y))
    assert status_c == status_w == kern.SOLVED
    assert it_warm < it_cold or not slack
    assert np.max(np.abs(x_warm - x_cold)) < 1e-4 * (1 + np.abs(x_cold).max())


def solve_with_cone(P, q, A, lo, hi, eq, cols, s_col, L, c, alpha, eps=1e-8):
    """The kernel's cold solve with the terminal cone: ``(status, iterations, x)``."""
    s = KktStructure(P, A, eq, ellipsoid=(cols, s_col, L))
    x, y = np.zeros(P.shape[0]), np.zeros(A.shape[0])
    status, it = s.kernel()(P.data, A.data, q, np.maximum(lo, -1e30), np.minimum(hi, 1e30), x,
                            y, 80, eps, 1e-9, 1.0, 10.0, True, c, alpha, False,
                            np.zeros(A.shape[0]), IPM_DEFAULTS["warm_slack_floor"],
                            IPM_DEFAULTS["warm_dual_floor"], IPM_DEFAULTS["warm_mu"],
                            np.zeros(cols.size + 1), IPM_DEFAULTS["eps_infeasible"])
    return status, it, x


def test_mehrotras_corrector_keeps_the_cone_qps_within_twenty_iterations():
    """Predictor-corrector convergence: every cold solve of 24 random QPs with the cone
    (``ellipsoid_qp``, with and without the slack) within 20 iterations (9-15 here). Without
    the cone's second-order term in the corrector one of them took 37, and all together more
    than twice as many."""
    counts = []
    for slack in (True, False):
        for seed in range(12):
            qp = ellipsoid_qp(np.random.default_rng(40 + seed), slack=slack)
            status, it, _ = solve_with_cone(*qp)
            assert status == kern.SOLVED
            counts.append(it)
    assert max(counts) <= 20


@pytest.mark.parametrize("excess", [1.0001018775092225, 1.001, 1.1])
def test_a_cone_out_of_reach_ends_in_a_status_not_an_exception(excess):
    """``x0 = excess`` against the cone ``|x0| <= 1`` (no slack): infeasible. Rounding puts the
    cone's pair on its boundary; the solve reports a status (here a non-finite iterate, the
    cone's determinant zero) where a division by zero used to raise out of the kernel."""
    P = sp.csc_matrix(np.eye(2))
    A = sp.csc_matrix(np.eye(2))
    status, _, _ = solve_with_cone(P, np.array([-0.9083487, -0.36525913]), A,
                                   np.array([excess, -1.0]), np.array([excess, 1.0]),
                                   np.array([True, False]), np.array([0]), -1, np.eye(1),
                                   np.zeros(1), 1.0, eps=1e-6)
    assert status in (kern.NUMERICAL, kern.STALLED, kern.MAX_ITER, kern.INFEASIBLE)


@pytest.mark.parametrize("seed", range(4))
def test_a_warm_start_reaches_the_same_optimum_in_fewer_iterations(seed):
    """Warm from the solution of a nearby QP (its cost moved by 2 %), the interior point finds
    the new optimum (the cold solve's, and Clarabel's value) in fewer iterations; warm from
    the QP's own solution, in no more (the start is pushed back to ``t z >= warm_mu`` on
    every row, so even an exact start takes a few iterations). A sign slip in the warm
    multipliers (OSQP's convention: positive on an upper bound) would start far from the
    central path."""
    rng = np.random.default_rng(10 + seed)
    P, q, A, lo, hi, eq = random_qp(rng)
    s = KktStructure(P, A, eq)
    status, _, x_prev, y_prev = solve_structure(P, q, A, lo, hi, eq, s=s)
    assert status == kern.SOLVED
    q2 = q * (1.0 + 0.02 * rng.standard_normal(q.size))
    st_cold, it_cold, x_cold, _ = solve_structure(P, q2, A, lo, hi, eq, s=s)
    st_warm, it_warm, x_warm, _ = solve_structure(P, q2, A, lo, hi, eq, s=s,
                                                  start=(x_prev, y_prev))
    assert st_cold == st_warm == kern.SOLVED
    assert it_warm < it_cold
    Pf = (P + P.T - sp.diags(P.diagonal())).toarray()
    value = 0.5 * x_warm @ Pf @ x_warm + q2 @ x_warm
    assert value == pytest.approx(clarabel_objective(P, q2, A, lo, hi, eq), rel=1e-6, abs=1e-6)
    assert np.max(np.abs(x_warm - x_cold)) < 1e-4 * (1 + np.max(np.abs(x_cold)))
    st_same, it_same, x_same, _ = solve_structure(P, q, A, lo, hi, eq, s=s,
                                                  start=(x_prev, y_prev))
    assert st_same == kern.SOLVED and it_same <= it_warm
    assert np.max(np.abs(x_same - x_prev)) < 1e-4 * (1 + np.max(np.abs(x_prev)))


def test_a_failed_solves_multipliers_start_no_solve():
    """After a failed solve the multipliers of the warm start may be NaN, infinite or huge
    (an infeasible QP drives them up): the next solve still starts strictly inside and finds
    the optimum. Each pair starts positive, off the boundary (``t z >= warm_mu``)."""
    rng = np.random.default_rng(3)
    P, q, A, lo, hi, eq = random_qp(rng)
    s = KktStructure(P, A, eq)
    _, _, x_ref, y_ref = solve_structure(P, q, A, lo, hi, eq, s=s)
    bad = y_ref.copy()
    bad[::3], bad[1::3] = np.nan, np.inf
    status, _, x, _ = solve_structure(P, q, A, lo, hi, eq, s=s, start=(x_ref, bad))
    assert status == kern.SOLVED and np.max(np.abs(x - x_ref)) < 1e-4 * (1 + np.abs(x_ref).max())
    pair = kern._warm_pair.py_func
    for t, z in [(np.nan, 1.0), (0.5, np.nan), (-np.inf, np.inf), (-2.0, 0.0), (3.0, 1e9)]:
        t2, z2 = pair(t, z, 0.03, 1e-5, 1.0)
        assert np.isfinite(t2) and np.isfinite(z2) and t2 >= 0.03 and z2 >= 1e-5
        assert t2 * z2 >= 1.0 - 1e-12


def test_infeasible_and_bad_data_are_statuses():
    rng = np.random.default_rng(0)
    P, q, A, lo, hi, eq = random_qp(rng)
    # rows 8 and 9 (inequalities) made contradictory: a_8 = e_8 + ..., so ask a_8 x >= 1e3
    lo2, hi2 = lo.copy(), hi.copy()
    lo2[eq.sum():] = np.where(np.isfinite(lo2[eq.sum():]), lo2[eq.sum():], -1e30)
    A2 = sp.vstack([A, A[[9]], -A[[9]]]).tocsc()
    lo3 = np.concatenate([lo2, [1e3, 1e3]])  # a x >= 1e3 and -a x >= 1e3: infeasible
    hi3 = np.concatenate([hi2, [np.inf, np.inf]])
    eq3 = np.concatenate([eq, [False, False]])
    status, it, _, y = solve_structure(P, q, A2, lo3, hi3, eq3, max_iter=40)
    assert status == kern.INFEASIBLE and it < 40
    # the multipliers are the certificate: A^T y ~ 0 and the bounds' support negative
    ymax = np.max(np.abs(y))
    assert np.max(np.abs(A2.T @ y)) <= 1e-4 * ymax
    assert lo3 @ np.minimum(y, 0.0) + np.where(np.isfinite(hi3), hi3, 0.0) @ np.maximum(y, 0.0) \
        < -1e-4 * ymax
    # without the test the iteration runs to its limit
    assert solve_structure(P, q, A2, lo3, hi3, eq3, max_iter=40, eps_inf=0.0)[0] != kern.SOLVED
    lo4 = lo.copy()
    lo4[-1] = hi[-1] + 1.0 if np.isfinite(hi[-1]) else 1.0
    hi4 = hi.copy()
    hi4[-1] = lo4[-1] - 2.0
    assert solve_structure(P, q, A, lo4, hi4, eq)[0] == kern.BAD_DATA


@pytest.mark.parametrize("gap", [1e-5, 1e-4])
def test_a_qp_infeasible_by_about_its_tolerance_stalls_early_and_says_so(gap):
    """``x0 + x1 + x2 = 1`` under bounds summing to ``1 - gap``: too close to feasible for a
    certificate, so the iterate approaches the point of least infeasibility, complementarity
    converging and the primal residual stuck. The solve stops there as stalled (the backend's
    "maximum iterations", which the controller retries on the soft QP) within 20 iterations,
    where it ran to the limit of 80 before (and, on a campaign's MPC QP, into a non-finite
    iterate)."""
    P = sp.csc_matrix(np.eye(3))
    A = sp.csc_matrix(np.array([[1.0, 1.0, 1.0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]))
    lo = np.array([1.0, -np.inf, -np.inf, -np.inf])
    hi = np.array([1.0, 0.3, 0.3, 0.4 - gap])
    eq = np.array([True, False, False, False])
    status, it, _, _ = solve_structure(P, np.zeros(3), A, lo, hi, eq, eps=1e-6, max_iter=80)
    assert status == kern.STALLED and it < 20
    feasible = hi.copy()
    feasible[3] = 0.4 + gap  # the same QP, feasible by the gap: solved, not stalled
    status, _, x, _ = solve_structure(P, np.zeros(3), A, lo, feasible, eq, eps=1e-6)
    assert status == kern.SOLVED and abs(x.sum() - 1.0) < 1e-6


@pytest.mark.parametrize("seed", range(6))
def test_the_infeasibility_test_never_stops_a_feasible_qp(seed):
    """The random QPs are feasible by construction, their optima on the bounds with multipliers
    up to ||q||: the test with a loose ``eps_inf`` still lets every one of them be solved."""
    rng = np.random.default_rng(seed)
    P, q, A, lo, hi, eq = random_qp(rng)
    status, _, x, _ = solve_structure(P, 1e3 * q, A, lo, hi, eq, eps_inf=1e-2)
    assert status == kern.SOLVED
    assert np.all(A @ x >= lo - 1e-6) and np.all(A @ x <= hi + 1e-6)


@pytest.mark.parametrize("c", [100.0, 1e4, 1e5])
@pytest.mark.parametrize("width", [1e-4, 1e-3])
def test_a_thin_feasible_slab_far_from_the_origin_is_not_called_infeasible(c, width):
    """min (x - c)^2 / 2 over c <= x <= c + width, written as two one-sided rows whose normals
    cancel, the optimum on the lower face: the rows' multipliers can look like a certificate
    (A^T y small against y, the bounds' support negative) unless the test weighs ||A^T y|| by
    the size of x. (Without that weight the kernel said infeasible at width 1e-4.)"""
    P = sp.csc_matrix(np.eye(1))
    A = sp.csc_matrix(np.array([[1.0], [-1.0]]))
    lo, hi = np.array([c, -(c + width)]), np.array([np.inf, np.inf])
    status, _, x, _ = solve_structure(P, np.array([-c]), A, lo, hi, np.zeros(2, dtype=bool))
    assert status == kern.SOLVED and c - 1e-6 * c <= x[0] <= c + width + 1e-6 * c


def test_the_interior_point_reports_an_infeasible_mpc_qp_in_few_iterations(quad_setup):
    """A quadcopter measured at vz = -5 (beyond |vz| <= 4; its inputs close 0.2 m/s per step)
    with hard state bounds: the hard QP is infeasible. The interior point says so within a
    fraction of its iteration limit, and the hybrid takes its verdict without going on with
    ADMM (OSQP needs many more iterations for its own)."""
    inside, outside = np.zeros(9), np.zeros(9)
    inside[2], inside[5] = 10.0, -3.0
    outside[2], outside[5] = 10.0, -5.0
    for solver in ("ipm", "osqp_ipm"):
        controller = mpc(quad_setup, solver, options={"state_bounds": "hard"})
        assert not controller.solve(inside, THETA).fallback  # the cold start
        plan = controller.solve(outside, THETA)
        assert plan.fallback and plan.status is SolveStatus.PRIMAL_INFEASIBLE
        assert plan.iterations < IPM_DEFAULTS["max_iter"] / 2 + (10 if solver != "ipm" else 0)
    osqp = mpc(quad_setup, "osqp", options={"state_bounds": "hard"})
    osqp.solve(inside, THETA)
    plan = osqp.solve(outside, THETA)
    assert plan.status is SolveStatus.PRIMAL_INFEASIBLE and plan.iterations > 100


def test_the_factor_on_the_fixed_pattern_is_the_kkt_matrix(quad_setup):
    """``factor`` on the structure's pattern (row patterns, ``rstart``, unsigned indices)
    gives ``L D L^T = K`` for a quasi-definite ``K`` of that pattern, and ``ldl_solve`` its
    inverse; on the random QP's pattern and on the MPC's."""
    rng = np.random.default_rng(4)
    P, _, A, _, _, eq = random_qp(rng, n=40, m_eq=12, m_in=40)
    for s in (KktStructure(P, A, eq), mpc(quad_setup, "osqp_ipm").backend._ipm.structure):
        N = s.n + s.ne
        rows = s.Ki.astype(np.int64)
        cols = np.repeat(np.arange(N), np.diff(s.Kp.astype(np.int64)))
        vals = rng.standard_normal(rows.size)
        diag = rows == cols
        # quasi-definite, by diagonal dominance: the variables' block positive definite, the
        # multipliers' negative definite
        off = np.abs(np.where(diag, 0.0, vals))
        dominance = np.bincount(rows, off, N) + np.bincount(cols, off, N)
        vals[diag] = s.sign[rows[diag]] * (1.0 + dominance[rows[diag]])
        Kx = np.ascontiguousarray(vals)
        Lx, D, Dinv, y = np.zeros(s.Li.size), np.zeros(N), np.zeros(N), np.zeros(N)
        replaced = kern.factor(N, s.Kp, s.Ki, Kx, s.Li, Lx, D, Dinv, s.rp, s.rc, s.rstart,
                               s.rpos, s.sign, kern.PIVOT_EPS, y)
        upper = sp.csc_matrix((vals, (rows, cols)), shape=(N, N)).toarray()
        K = upper + np.triu(upper, 1).T
        L = np.eye(N)
        L[s.Li.astype(np.int64), np.repeat(np.arange(N), np.diff(s.Lp.astype(np.int64)))] = Lx
        assert replaced == 0 and np.all(D * s.sign > 0)
        assert np.allclose(L @ np.diag(D) @ L.T, K, rtol=0, atol=1e-9 * np.abs(K).max())
        b = rng.standard_normal(N)
        x = b.copy()
        kern.ldl_solve(N, s.Lp, s.Li, Lx, Dinv, x)
        assert np.allclose(K @ x, b, rtol=0, atol=1e-8 * np.abs(b).max() * np.abs(K).max())
        # every index array the numeric kernels read is unsigned (kern.INDEX), E_pos aside
        # (its -1 marks an entry with no position)
        index = {name: a for name, a in vars(s).items()
                 if isinstance(a, np.ndarray) and a.dtype.kind in "iu" and name != "E_pos"}
        assert index and all(a.dtype == kern.INDEX for a in index.values()), {
            name: a.dtype for name, a in index.items()}


def test_minimum_degree_orders_every_node_once_and_keeps_the_factor_sparse(quad_setup):
    rng = np.random.default_rng(1)
    P, _, A, _, _, eq = random_qp(rng, n=60, m_eq=20, m_in=60)
    s = KktStructure(P, A, eq)
    assert sorted(s.iperm.tolist()) == list(range(s.n + s.ne))
    # the MPC's KKT matrix (horizon 30, banded by stages): a factor of a few per cent of dense
    mpc_s = mpc(quad_setup, "osqp_ipm").backend._ipm.structure
    assert mpc_s.nnz_L < (mpc_s.n + mpc_s.ne) ** 2 / 50
    # a path graph is eliminated from its ends (no fill); a star from its leaves, centre last
    order = minimum_degree(6, np.arange(5), np.arange(1, 6))
    assert order[0] in (0, 5) and sorted(order.tolist()) == list(range(6))
    star = minimum_degree(5, np.zeros(4, np.int64), np.arange(1, 5))
    assert 0 in star[-2:].tolist() and sorted(star.tolist()) == list(range(5))


def mpc(quad_setup, solver, **kwargs):
    model, Q, R, ing = quad_setup
    return MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, **ing, **kwargs)


def closed_loop(controller, steps=25):
    x, plans = X0.copy(), []
    for _ in range(steps):
        plan = controller.solve(x, THETA)
        plans.append(plan)
        x = np.asarray(plan.states)[1]
    return x, plans


@pytest.mark.parametrize("terminal", ["ellipsoid", "polytope"])
def test_ipm_plans_match_clarabel_on_the_mpc_qp(quad_setup, terminal):
    # the same QP (cuts or polytope, polygons for the norms): Clarabel as a pure QP solver
    a = mpc(quad_setup, "ipm", terminal=terminal).solve(X0, THETA)
    b = mpc(quad_setup, "clarabel_qp", terminal=terminal).solve(X0, THETA)
    assert a.status is SolveStatus.SOLVED
    assert np.max(np.abs(np.asarray(a.inputs) - np.asarray(b.inputs))) < 2e-3
    x, plans = closed_loop(mpc(quad_setup, "ipm", terminal=terminal))
    assert all(p.status is SolveStatus.SOLVED for p in plans)
    assert not any(p.fallback for p in plans)
    reference, _ = closed_loop(mpc(quad_setup, "clarabel_qp", terminal=terminal))
    assert np.linalg.norm(x[:3] - X0[:3]) > 3.0  # it moved towards theta ...
    assert np.max(np.abs(x - reference)) < 1e-3  # ... as the same QPs solved by Clarabel


def test_hybrid_is_osqp_while_osqp_meets_its_budget(quad_setup):
    plain = mpc(quad_setup, "osqp", solver_settings={"max_iter": 4000})
    hybrid = mpc(quad_setup, "osqp_ipm", solver_settings={"admm_budget": 4000})
    for _ in range(3):
        a, b = plain.solve(X0, THETA), hybrid.solve(X0, THETA)
        assert np.array_equal(np.asarray(a.inputs), np.asarray(b.inputs))
        assert a.iterations == b.iterations


def test_hybrid_hands_an_unsolved_qp_to_the_interior_point(quad_setup):
    hybrid = mpc(quad_setup, "osqp_ipm", solver_settings={"admm_budget": 1})
    exact = mpc(quad_setup, "clarabel_qp")
    a, b = hybrid.solve(X0, THETA), exact.solve(X0, THETA)
    backend = hybrid.backend
    assert isinstance(backend, HybridBackend) and backend.ipm_solves >= 1
    assert a.status is SolveStatus.SOLVED
    assert np.max(np.abs(np.asarray(a.inputs) - np.asarray(b.inputs))) < 2e-3


def _record_paths(backend):
    """The hybrid's solves, recorded as ``"held"`` (straight to the interior point) or
    ``"after"`` (OSQP first, then the interior point) or ``"osqp"``."""
    paths, real = [], backend.solve
    backend.results = []

    def solve():
        result = real()
        backend.results.append(result)
        raw = result.raw_status
        paths.append("held" if "held" in raw else "after" if "interior" in raw else "osqp")
        return result

    backend.solve = solve
    return paths


@pytest.mark.parametrize(("settings", "holds"), [
    ({}, [3, 6, 12, 12]),  # the default: hold 3, probe, hold twice as long, up to 12
    ({"ipm_hold": 4, "ipm_hold_max": 4}, [4, 4, 4, 4]),  # no doubling
    ({"ipm_hold": 2, "ipm_hold_max": 32}, [2, 4, 8, 16]),  # twice as long after each probe
    ({"ipm_hold": 1, "ipm_hold_after": 3, "ipm_hold_after_setup": 3, "ipm_hold_max": 2},
     [1, 2, 2, 2]),
    ({"ipm_hold_after_setup": 2}, [3, 6, 12, 12]),  # the first hold after two handovers
    ({"ipm_hold": 0}, [])])  # no hold
def test_hybrid_holds_the_interior_point_after_handovers_in_a_row(quad_setup, settings, holds):
    """With OSQP never solving within its budget (1 iteration), the hybrid goes straight to
    the interior point after ``ipm_hold_after_setup`` handovers in a row (a new workspace),
    for ``ipm_hold`` solves, then probes OSQP again, holding again after each probe that fails
    (twice as long, up to ``ipm_hold_max``). The held solves solve the same QPs: the closed
    loop is Clarabel's."""
    hybrid = mpc(quad_setup, "osqp_ipm", solver_settings={"admm_budget": 1, **settings})
    paths = _record_paths(hybrid.backend)
    x, plans = closed_loop(hybrid, steps=30)
    assert all(p.status is SolveStatus.SOLVED and not p.fallback for p in plans)
    expected = ["after"] * (settings.get("ipm_hold_after_setup", 1) if holds else 12)
    for h in holds:
        expected += ["held"] * h + ["after"]
    # later, OSQP solves the settled loop in 1 (a probe there is solved: the hold ends)
    settled = paths.index("osqp") if "osqp" in paths else len(paths)
    n = min(len(expected), settled, 24)
    assert n >= 12 and paths[:n] == expected[:n]
    reference, _ = closed_loop(mpc(quad_setup, "clarabel_qp"), steps=30)
    assert np.max(np.abs(x - reference)) < 1e-3


def test_after_a_qp_osqp_solved_the_hold_waits_for_ipm_hold_after_handovers(quad_setup):
    """``ipm_hold_after_setup`` (1) counts only on a new workspace: once OSQP has solved a QP
    (a time limit does not count), ``ipm_hold_after`` (2) handovers in a row start the next
    hold; set up again, one does."""
    backend = mpc(quad_setup, "osqp_ipm", solver_settings={"admm_budget": 4000}).backend
    backend.setup(backend._problem)
    backend._handed_over(False)
    assert backend._hold_left == 3  # a new workspace: the first handover starts the hold
    backend.setup(backend._problem)
    backend.set_time_limit(1e-9)  # a result that is no handover: still a new workspace
    assert backend.solve().status is SolveStatus.TIME_LIMIT
    backend.set_time_limit(None)
    backend._handed_over(False)
    assert backend._hold_left == 3
    backend.setup(backend._problem)
    first = backend.solve()  # OSQP solves it (within its budget of 4000)
    assert first.status is SolveStatus.SOLVED and "interior" not in first.raw_status
    backend._handed_over(False)
    assert backend._hold_left == 0
    backend._handed_over(False)
    assert backend._hold_left == 3
    backend.setup(backend._problem)
    backend._handed_over(False)
    assert backend._hold_left == 3


def test_the_hybrids_recorded_settings_given_back_are_the_same_settings(quad_setup):
    """``settings`` records the budget as OSQP's ``max_iter`` beside ``osqp_max_iter``: given
    back (a run's summary.json), they make the same backend."""
    first = mpc(quad_setup, "osqp_ipm", solver_settings={"max_iter": 900}).backend.settings
    assert first["max_iter"] == first["admm_budget"] == 10 and first["osqp_max_iter"] == 900
    again = mpc(quad_setup, "osqp_ipm", solver_settings=dict(first)).backend.settings
    assert again == first


def test_set_up_again_the_hybrid_forgets_its_deadline(quad_setup):
    """As OSQP's own limit after a new workspace: a deadline set before ``setup`` does not
    cut the solves after it."""
    import time

    hybrid = mpc(quad_setup, "osqp_ipm")
    hybrid.solve(X0, THETA)
    hybrid.backend.set_time_limit(1e-4)
    time.sleep(2e-3)
    hybrid.backend.setup(hybrid.problem)
    assert hybrid.backend.solve().status is SolveStatus.SOLVED


def test_a_held_interior_point_that_fails_hands_the_qp_to_osqp_alone(quad_setup, monkeypatch):
    """A held solve whose interior point fails is solved by OSQP (its budget, then on), not by
    a second interior point on the same QP, and the hold ends."""
    from ltv_mpc.solvers.ipm_ import InteriorPoint

    hybrid = mpc(quad_setup, "osqp_ipm",
                 solver_settings={"admm_budget": 1, "ipm_hold_after_setup": 2})
    paths = _record_paths(hybrid.backend)
    real, calls = InteriorPoint.solve, {"n": 0}

    def third_fails(self, *args, **kwargs):
        calls["n"] += 1
        got = real(self, *args, **kwargs)
        return (kern.NUMERICAL, *got[1:]) if calls["n"] == 3 else got

    monkeypatch.setattr(InteriorPoint, "solve", third_fails)
    x = X0.copy()
    for _ in range(5):
        plan = hybrid.solve(x, THETA)
        assert plan.status is SolveStatus.SOLVED and not plan.fallback
        x = np.asarray(plan.states)[1]
    # after, after, held (fails: OSQP on), then OSQP first again (the hold ended)
    assert paths[:4] == ["after", "after", "after", "after"]
    assert "ADMM on" in hybrid.backend.results[2].raw_status
    # one interior point per backend solve (cut re-solves included), none twice
    assert calls["n"] == len(hybrid.backend.results)


def test_osqp_after_held_solves_solves_the_current_qp(quad_setup, monkeypatch):
    """OSQP's workspace is not updated while the interior point is held: when OSQP runs
    again, it must get every change since (vectors and matrices), and its warm start after
    them. Its plan is then a fresh OSQP's on the same QP."""
    from ltv_mpc.solvers.osqp_ import OsqpBackend

    tight = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 20000}
    hybrid = mpc(quad_setup, "osqp_ipm", solver_settings={**tight, "admm_budget": 20000,
                                                          "ipm_hold": 2, "ipm_hold_max": 2,
                                                          "ipm_hold_after_setup": 2})
    paths = _record_paths(hybrid.backend)
    real = OsqpBackend.solve
    calls = {"n": 0}

    def failing_twice(self):
        calls["n"] += 1
        result = real(self)
        if calls["n"] > 2:
            return result
        return replace(result, status=SolveStatus.MAX_ITERATIONS, iterations=20000)

    monkeypatch.setattr(OsqpBackend, "solve", failing_twice)
    x = X0.copy()
    for _ in range(5):
        plan = hybrid.solve(x, THETA)
        x = np.asarray(plan.states)[1]
    assert paths[:5] == ["after", "after", "held", "held", "osqp"]
    fresh = OsqpBackend("osqp", tight)
    fresh.setup(hybrid.problem)
    expected, got = fresh.solve(), hybrid.backend.results[-1]
    assert expected.status is SolveStatus.SOLVED and got.status is SolveStatus.SOLVED
    assert np.max(np.abs(got.x - expected.x)) < 1e-6 * (1 + np.max(np.abs(expected.x)))


def test_hybrid_goes_on_with_admm_when_the_interior_point_fails(quad_setup):
    hybrid = mpc(quad_setup, "osqp_ipm",
                 solver_settings={"admm_budget": 1, "ipm": {"max_iter": 1}})
    plan = hybrid.solve(X0, THETA)
    assert plan.status is SolveStatus.SOLVED and plan.iterations > 2
    assert hybrid.backend.ipm_solves >= 1


@pytest.mark.parametrize(("settings", "field"), [
    ({"admm_budget": 0}, "admm_budget"), ({"ipm": {"eps": -1}}, "eps"),
    ({"ipm": {"tolerance": 1}}, "solver_settings['ipm'] key"), ({"ipm": 3}, "ipm"),
    ({"admm_budget": True}, "admm_budget"), ({"ipm": {"max_iter": True}}, "['ipm']['max_iter']"),
    ({"ipm": {"eps": float("inf")}}, "['ipm']['eps']"), ({"ipm": {"eps": True}}, "eps"),
    ({"ipm_hold": 8, "ipm_hold_max": 4}, "['ipm_hold_max']: got 4, expected an integer >= "
                                         "ipm_hold (8)"),
    ({"ipm_hold_after": 0}, "ipm_hold_after"), ({"ipm_hold": -1}, "ipm_hold"),
    ({"ipm": {"warm_mu": 0}}, "warm_mu"), ({"ipm": {"warm_start": "yes"}}, "warm_start"),
    ({"ipm": {"eps_infeasible": -1e-4}}, "['ipm']['eps_infeasible']: got -0.0001, expected a "
                                         "finite number >= 0"),
    ({"osqp_max_iter": 0}, "['osqp_max_iter']"),
    # a misspelled key: the keys there are, OSQP's and the hybrid's
    ({"ipm_hold_aftr_setup": 2}, "solver_settings key: got 'ipm_hold_aftr_setup', expected "
                                 "one of adaptive_rho"),
    ({"ipm_hold_aftr_setup": 2}, "ipm_hold_after_setup"), ({"eps_rell": 1e-3}, "eps_rel, ")])
def test_bad_settings_are_one_line_errors(quad_setup, settings, field):
    with pytest.raises(ConfigError) as err:
        mpc(quad_setup, "osqp_ipm", solver_settings=settings)
    assert field in str(err.value) and "\n" not in str(err.value)


@pytest.mark.slow
def test_wind_lands_with_the_hybrid_on_the_inner_polytope():
    """The real-time configuration of docs/tuning.md ("Cutting the tail") on the paper's
    ``wind``: it lands after rendezvous, with the theta updates of OSQP's run within 2."""
    from sim.runner import run_scenario
    from sim.scenario import builtin

    s = run_scenario(builtin("wind"), solver="osqp_ipm", terminal="polytope").summary
    assert s["landed"] and s["rendezvous"] and s["rendezvous_time"] <= s["touchdown_time"]
    assert abs(s["theta_updates"] - 22) <= 2  # tests/sim/test_paper_regression.py: 22
    assert s["agents"][0]["fallback_steps"] == 0


IPM_PROBE = """
import json
import numpy as np, scipy.sparse as sp
from ltv_mpc.solvers import ipm_kernels as kern
from ltv_mpc.solvers.ipm_ import KktStructure
P = sp.csc_matrix(np.eye(2)); A = sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 0.0]]))
s = KktStructure(P, A, np.array([True, False]))
x, y = np.zeros(2), np.zeros(2)
status, _ = s.kernel()(P.data, A.data, np.zeros(2), np.array([1.0, -1e30]),
                       np.array([1.0, 0.2]), x, y, 50, 1e-9, 1e-9, 1.0, 10.0,
                       False, np.zeros(0), 0.0, False, np.zeros(2), 0.03, 1e-5, 1.0, np.zeros(1),
                       1e-4)
names = ("ipm_solve", "etree", "row_patterns")  # called from Python (the rest inside)
stats = [getattr(kern, n).stats for n in names]
print(json.dumps({"status": int(status), "x": x.tolist(),
                  "hits": sum(sum(st.cache_hits.values()) for st in stats),
                  "misses": sum(sum(st.cache_misses.values()) for st in stats)}))
"""


def test_the_interior_point_compiles_once_and_the_next_process_loads_it(tmp_path):
    import json
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    env.pop("NUMBA_DISABLE_JIT", None)
    runs = [json.loads(subprocess.run([sys.executable, "-c", IPM_PROBE], env=env,
                                      capture_output=True, text=True, check=True).stdout)
            for _ in range(2)]
    # min x1^2 + x2^2 / 2 with x1 + x2 = 1, x1 <= 0.2: x = (0.2, 0.8)
    assert runs[0]["status"] == kern.SOLVED
    np.testing.assert_allclose(runs[0]["x"], [0.2, 0.8], atol=1e-7)
    assert runs[0]["misses"] > 0
    assert runs[1]["misses"] == 0 and runs[1]["hits"] == 3 and runs[1]["x"] == runs[0]["x"]


def test_a_far_bound_neither_loosens_the_equalities_nor_slows_the_solve():
    """A row bounded by 1e6 (the controller's "no bound" placeholder of a one-sided state
    floor) must not make the primal test relative to 1e6, nor dominate the start."""
    rng = np.random.default_rng(3)
    P, q, A, lo, hi, eq = random_qp(rng)
    lo2, hi2 = lo.copy(), hi.copy()
    free = ~eq & ~np.isfinite(hi)
    hi2[free] = 1e6  # far upper bounds on the rows bounded below only
    base, far = solve_structure(P, q, A, lo, hi, eq), solve_structure(P, q, A, lo2, hi2, eq)
    assert base[0] == far[0] == kern.SOLVED
    ax = A @ far[2]
    assert np.max(np.abs(ax[eq] - lo[eq])) < 1e-6 * (1 + np.max(np.abs(ax)))
    assert far[1] <= base[1] + 3  # about the same iterations
    np.testing.assert_allclose(far[2], base[2], atol=1e-5)


def _osqp_stops_with(monkeypatch, status, iterations):
    """OSQP's solve, replaced by one that stops at ``status`` after ``iterations``."""
    from ltv_mpc.solvers.base import SolveResult
    from ltv_mpc.solvers.osqp_ import OsqpBackend

    real = OsqpBackend.solve

    def stopped(self):
        result = real(self)
        return SolveResult(status=status, x=result.x, y=result.y, iterations=iterations,
                           solve_ms=result.solve_ms, raw_status=status.value,
                           solver_ms=result.solver_ms)

    monkeypatch.setattr(OsqpBackend, "solve", stopped)


@pytest.mark.parametrize("status", [SolveStatus.SOLVED_INACCURATE, SolveStatus.MAX_ITERATIONS])
def test_an_inaccurate_stop_at_the_budget_goes_to_the_interior_point(quad_setup, monkeypatch,
                                                                      status):
    """OSQP at its iteration limit may call a QP "solved inaccurate" (ten times its
    tolerances): the hybrid does not accept that either."""
    hybrid = mpc(quad_setup, "osqp_ipm")
    _osqp_stops_with(monkeypatch, status, 10)
    plan = hybrid.solve(X0, THETA)
    assert hybrid.backend.ipm_solves >= 1 and plan.status is SolveStatus.SOLVED


def test_an_infeasibility_verdict_stands_when_the_interior_point_fails(quad_setup, monkeypatch):
    hybrid = mpc(quad_setup, "osqp_ipm", solver_settings={"ipm": {"max_iter": 1}},
                 options={"state_bounds": "hard"})
    _osqp_stops_with(monkeypatch, SolveStatus.PRIMAL_INFEASIBLE, 10)
    result = hybrid.backend.solve()
    assert hybrid.backend.ipm_solves == 1 and result.status is SolveStatus.PRIMAL_INFEASIBLE
    assert result.iterations == 10  # no ADMM after the verdict


def test_a_stalled_interior_point_is_the_hybrids_result(quad_setup, monkeypatch):
    """A stall (a QP infeasible by about the tolerance) stands as the hybrid's result, as an
    infeasibility verdict does: maximum iterations (the controller's cue for the soft QP),
    without ADMM going on to a point that breaks a bound by as much."""
    from ltv_mpc.solvers.ipm_ import InteriorPoint

    hybrid = mpc(quad_setup, "osqp_ipm", solver_settings={"admm_budget": 1})
    real = InteriorPoint.solve

    def stalls(self, *args, **kwargs):
        return (kern.STALLED, *real(self, *args, **kwargs)[1:])

    monkeypatch.setattr(InteriorPoint, "solve", stalls)
    result = hybrid.backend.solve()
    assert hybrid.backend.ipm_solves == 1
    assert result.status is SolveStatus.MAX_ITERATIONS and "stalled" in result.raw_status
    assert "ADMM on" not in result.raw_status


def test_no_interior_point_past_the_deadline(quad_setup, monkeypatch):
    hybrid = mpc(quad_setup, "osqp_ipm")
    _osqp_stops_with(monkeypatch, SolveStatus.MAX_ITERATIONS, 10)
    hybrid.backend.set_time_limit(0.0)
    result = hybrid.backend.solve()
    assert hybrid.backend.ipm_solves == 0 and not result.status.usable
    hybrid.backend.set_time_limit(None)
    assert hybrid.backend.solve().status is SolveStatus.SOLVED
    assert hybrid.backend.ipm_solves == 1


@pytest.mark.parametrize("case", ["x1000", "z1000"])
def test_one_km_from_the_origin_the_interior_point_solves_and_its_plans_keep_the_bounds(case):
    """Far from the origin the QP's numbers are large (a terminal slack of thousands): the
    interior point still solves every step within its iteration limit, and its iterates stay
    inside the bounds (OSQP's own plans exceed them there, docs/tuning.md "Hard bounds")."""
    from benchmarks.far_starts import run_case

    r = run_case(case, "ipm", False, 12)
    assert r["fallback_steps"] == 0 and r["not_solved_steps"] == 0
    assert r["plan_excess"] <= 1e-9 and r["plant_excess"] <= 1e-9


def test_the_run_records_the_hybrids_settings_as_json_objects(tmp_path):
    import json

    from sim.runner import run_scenario
    from sim.scenario import builtin

    run_scenario(builtin("nominal").replace(duration=0.3), solver="osqp_ipm", out_dir=tmp_path,
                 solver_settings={"max_iter": 5})
    agent = json.loads((tmp_path / "summary.json").read_text())["agents"][0]["solver_settings"]
    assert agent["ipm"] == {"eps": 1e-6, "max_iter": 80, "delta": 1e-9, "eps_infeasible": 1e-4,
                            "initial_slack": 1.0,
                            "initial_dual": 10.0, "warm_start": True, "warm_slack_floor": 0.03,
                            "warm_dual_floor": 1e-5, "warm_mu": 1.0}
    assert agent["ipm_hold"] == 3 and agent["ipm_hold_after"] == 2 and agent["ipm_hold_max"] == 12
    assert agent["admm_budget"] == 5 and agent["osqp_max_iter"] == 5  # the budget in effect
