"""The assembled QP against a dense reference built independently, and its fixed pattern."""

from __future__ import annotations

import numpy as np
import pytest
import qpsolvers
import scipy.sparse as sp

from ltv_mpc import MPC
from ltv_mpc.discretize import linearize, rollout


def dense_reference(model, Q, R, P, dt, N, x0, theta, U_ref, trust, facets):
    """The paper's cost, dynamics and boxes written out densely by hand (slack fixed at 0)."""
    nx, nu = model.nx, model.nu
    n = (N + 1) * nx + N * nu + 1
    xi = lambda k: slice(k * nx, (k + 1) * nx)  # noqa: E731
    ui = lambda k: slice((N + 1) * nx + k * nu, (N + 1) * nx + (k + 1) * nu)  # noqa: E731
    x_bar, u_bar = model.steady_state(theta)
    H = np.zeros((n, n))
    g = np.zeros(n)
    for k in range(N):
        H[xi(k), xi(k)] = 2 * dt * Q
        g[xi(k)] = -2 * dt * Q @ x_bar
        H[ui(k), ui(k)] = 2 * dt * R
        g[ui(k)] = -2 * dt * R @ u_bar
    H[xi(N), xi(N)] = 2 * P
    g[xi(N)] = -2 * P @ x_bar
    H[-1, -1] = 2.0
    g[-1] = 1e3
    X_ref = rollout(model, x0, U_ref, dt)
    Ad, Bd, F = linearize(model, X_ref, U_ref, dt)
    Aeq = np.zeros(((N + 1) * nx + 1, n))
    beq = np.zeros((N + 1) * nx + 1)
    Aeq[:nx, xi(0)] = np.eye(nx)
    beq[:nx] = x0
    for k in range(N):
        r = slice((k + 1) * nx, (k + 2) * nx)
        Aeq[r, xi(k + 1)] = np.eye(nx)
        Aeq[r, xi(k)] = -Ad[k]
        Aeq[r, ui(k)] = -Bd[k]
        beq[r] = F[k] - Ad[k] @ X_ref[k] - Bd[k] @ U_ref[k]
    Aeq[-1, -1] = 1.0  # terminal="none": the slack is fixed at zero
    lb = np.full(n, -np.inf)
    ub = np.full(n, np.inf)
    for k in range(N):
        lb[ui(k)] = np.maximum(model.u_lower, U_ref[k] - trust)
        ub[ui(k)] = np.minimum(model.u_upper, U_ref[k] + trust)
    for k in range(1, N + 1):
        lb[xi(k)] = model.x_lower
        ub[xi(k)] = model.x_upper
    # the speed polygon, from its definition (radius reduced by the box of the third component)
    G, h = [], []
    for con in model.norm_constraints:
        boxed = [i for i in con.indices if np.isfinite(model.x_upper[i])]
        free = [i for i in con.indices if i not in boxed]
        radius = np.sqrt(con.bound**2 - sum(model.x_upper[i] ** 2 for i in boxed))
        for k in range(1, N + 1):
            for j in range(facets):
                a = (j + 0.5) * 2 * np.pi / facets
                row = np.zeros(n)
                row[k * nx + free[0]] = np.cos(a)
                row[k * nx + free[1]] = np.sin(a)
                G.append(row)
                h.append(radius * np.cos(np.pi / facets))
    return H, g, np.array(G), np.array(h), Aeq, beq, lb, ub


@pytest.mark.parametrize("which", ["quad", "boat"])
def test_assembled_qp_equals_dense_reference(which, quad_setup, boat_setup):
    model, Q, R, extra = quad_setup if which == "quad" else boat_setup
    N, dt = 6, 0.1
    mpc = MPC(model, horizon=N * dt, dt=dt, Q=Q, R=R, terminal="none", solver="osqp", **extra,
              solver_settings={"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 100000,
                               "polishing": True, "scaling": 10},
              options={"cold_start_iterations": 1, "cold_start_proximal": 0.0})
    rng = np.random.default_rng(5)
    x0 = np.zeros(model.nx)
    x0[:2] = rng.uniform(-2, 2, 2)
    theta = np.array([0.5, -0.5, 0.0])
    plan = mpc.solve(x0, theta)
    _, u_bar = model.steady_state(theta)
    U_ref = np.tile(u_bar, (N, 1))
    H, g, G, h, Aeq, beq, lb, ub = dense_reference(
        model, Q, R, mpc.P_terminal, dt, N, x0, theta, U_ref, mpc._trust, 8)
    # same matrices: our upper-triangular P is the dense Hessian's upper triangle
    np.testing.assert_allclose(mpc.layout.P.toarray(), np.triu(H), atol=1e-12)
    csc = sp.csc_matrix
    sol = qpsolvers.solve_qp(csc(H), g, csc(G), h, csc(Aeq), beq, lb, ub, solver="clarabel",
                             tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert sol is not None
    z = np.concatenate([plan.states.ravel(), plan.inputs.ravel(), [0.0]])
    obj = lambda v: 0.5 * v @ H @ v + g @ v  # noqa: E731
    assert obj(z) == pytest.approx(obj(sol), rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(plan.inputs.ravel(), sol[mpc.layout.u_cols.ravel()], atol=1e-4)


@pytest.mark.parametrize("solver", ["osqp", "osqp_ipm"])
def test_pattern_never_changes_and_solver_set_up_once(quad_setup, solver):
    model, Q, R, extra = quad_setup
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, **extra)
    A, P = mpc.layout.A, mpc.layout.P
    before = (A.indptr.copy(), A.indices.copy(), P.indptr.copy(), P.indices.copy())
    data_id = (id(A.data), id(P.data))
    workspace = mpc.backend._solver
    structure = getattr(getattr(mpc.backend, "_ipm", None), "structure", None)
    x = np.zeros(9)
    x[:3] = [4.0, 2.0, 5.0]
    theta = np.array([-0.67, -0.33, 0.0])
    changed = own = 0
    last = A.data.copy()
    for k in range(40):
        plan = mpc.solve(x, theta + (0.1 * (k % 3)) * np.array([0, 1.0, 0]))
        x = rollout(model, x, plan.inputs[:1], 0.1)[1]
        if plan.solver == mpc.solver:  # not a step taken by the conic delegate
            own += 1
            changed += int(not np.array_equal(last, A.data))
        last = A.data.copy()
    after = (A.indptr, A.indices, P.indptr, P.indices)
    for b, a in zip(before, after, strict=True):
        np.testing.assert_array_equal(b, a)
    assert (id(A.data), id(P.data)) == data_id  # values were written in place
    assert mpc.backend._solver is workspace  # OSQP workspace set up once
    if solver == "osqp_ipm":  # and the interior point's structure
        assert structure is not None and mpc.backend._ipm.structure is structure
    assert own >= 30 and changed == own  # the values really did change at every own step


@pytest.mark.parametrize("path", ["extension", "public", "fresh"])
def test_rejected_osqp_update_is_a_failed_solve_not_a_stale_one(quad_setup, path, capfd):
    """OSQP refuses data with ``l > u`` (a non-zero code, the old data kept); solving then
    would return the *previous* QP's solution as "solved". The backend must report a failure
    instead, and the next valid update must send everything again."""
    model, Q, R, extra = quad_setup
    mpc = MPC(model, horizon=1.0, dt=0.1, Q=Q, R=R, **extra,
              solver="osqp_fresh" if path == "fresh" else "osqp")
    x0 = np.zeros(9)
    x0[:3] = [0.3, -0.2, 0.5]
    assert mpc.solve(x0, np.zeros(3)).status.usable
    backend, prob = mpc.backend, mpc.problem
    if path == "public":
        backend._ext = None  # the fallback through osqp.OSQP.update
    row = int(mpc.layout.rows_ubox[0, 0])
    good_l = prob.l[row]
    prob.l[row] = prob.u[row] + 1.0
    backend.update(prob)
    result = backend.solve()
    capfd.readouterr()  # OSQP prints its own "ERROR in osqp_update_data_vec"
    assert result.status.name == "FAILED" and result.x is None, result
    assert any(w in result.raw_status for w in ("l > u", "error code", "setup")), result
    if path != "fresh":  # (a new workspace takes everything anyway)
        assert prob.A_changed and prob.P_changed  # everything is re-sent with the next update
    prob.l[row] = good_l
    backend.update(prob)
    assert backend.solve().status.usable
