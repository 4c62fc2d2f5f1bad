"""Hard bounds that hold on the plant, and the soft QP that brings a broken bound back.

Each closed loop integrates the plant with :func:`sim.plant.plant_step` (RK4 in 10 substeps),
undisturbed, and measures every bound of the model on the recorded states and applied inputs
with :func:`sim.runner.constraint_excess`.
"""

from __future__ import annotations

import numpy as np
import pytest

from ltv_mpc import MPC, Boat, Quadcopter
from ltv_mpc.controller.bounds import bounded_step
from sim.plant import plant_step
from sim.runner import constraint_excess
from tests.conftest import Q_BOAT, Q_QUAD, R_BOAT, R_QUAD, fast_ingredients

#: OSQP's own defaults (the "generic" settings), against the tuned ones of the model.
GENERIC_OSQP = {"eps_abs": 1e-3, "eps_rel": 1e-3, "scaling": 10, "polishing": False}
SETTINGS = [("osqp", None), ("osqp", GENERIC_OSQP), ("clarabel", None)]
SETTING_IDS = ["osqp-tuned", "osqp-generic", "clarabel"]
TOLERANCE = 1e-5


def _controller(kind, solver="osqp", settings=None, **options):
    if kind == "boat":
        model, Q, R, alpha = Boat(), Q_BOAT, R_BOAT, 1.2111
    else:
        model, Q, R, alpha = Quadcopter(), Q_QUAD, R_QUAD, 0.196
    return MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, solver_settings=settings,
               options=options or None, **fast_ingredients(model, Q, R, alpha))


def _closed_loop(mpc, x0, theta, steps):
    x = np.asarray(x0, dtype=float)
    X, U, plans = [x], [], []
    for k in range(steps):
        plan = mpc.solve(x, theta)
        x = plant_step(mpc.model, x, plan.first_input, 0.1 * k, 0.1)
        X.append(x)
        U.append(plan.first_input)
        plans.append(plan)
    return np.array(X), np.array(U), plans


CASES = {
    # (kind, x0, theta, steps, the bound that is active, the distance the loop must close);
    # on main (absolute coordinates, no correction) these exceeded their bound on OSQP
    # |omega| <= 0.5 active from the start (exceeded by 3.7e-3)
    "boat": ("boat", [4.0, -5.0, 1.0, 1.0, 0.5, 0.1], [-2.0, 2.0, 0.0], 40, "omega", 3.0),
    # |vz| <= 4 active on the descent from 1 km (exceeded by 0.7 m/s, 1.07 generic)
    "quad-z1000": ("quad", [0, 0, 1000.0, 0, 0, 0, 0, 0, 0], [0.0, 0.0, 0.0], 40, "vz", 10.0),
}


def _closeness(model, X, name):
    """Largest ``|x_i|`` minus its bound along ``X`` (0: the bound is active)."""
    i = model.state_names.index(name)
    return float(np.max(np.abs(X[:, i])) - model.x_upper[i])


@pytest.mark.parametrize(("solver", "settings"), SETTINGS, ids=SETTING_IDS)
@pytest.mark.parametrize("case", list(CASES))
def test_every_bound_holds_on_the_plant(case, solver, settings):
    kind, x0, theta, steps, active, progress = CASES[case]
    mpc = _controller(kind, solver, settings)
    X, U, plans = _closed_loop(mpc, x0, theta, steps)
    excess = constraint_excess(mpc.model, X, U)
    assert max(excess.values()) <= TOLERANCE, excess
    assert not any(p.fallback for p in plans)
    # the bound is active (so a violation would show), and the loop closes the distance
    assert _closeness(mpc.model, X, active) >= -0.02
    Y = X @ mpc.model.C.T
    assert np.linalg.norm(Y[0] - theta) - np.linalg.norm(Y[-1] - theta) >= progress


@pytest.mark.parametrize("solver", ["osqp", "clarabel", "piqp"])
def test_a_qp_in_deviations_has_the_same_solution(solver):
    """The backends solve for ``z - origin``: moving the origin moves nothing in the answer."""
    pytest.importorskip("piqp" if solver == "piqp" else solver)
    tight = {"osqp": {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 20000, "polishing": True},
             "clarabel": {}, "piqp": {}}[solver]
    mpc = _controller("quad", solver, tight)
    x0 = np.array([3.0, -2.0, 6.0, 0.5, 0.0, -1.0, 0.1, 0.0, 0.0])
    plan = mpc.solve(x0, [0.0, 0.0, 0.0])
    assert plan.status.usable
    prob, backend = mpc.problem, mpc.backend
    solutions = []
    for origin in (np.zeros(mpc.layout.n), mpc._writer.z + 0.5):
        prob.origin, prob.shifted = origin, True
        backend.setup(prob)
        result = backend.solve()
        assert result.status.usable and result.x is not None
        solutions.append(result.x)
    np.testing.assert_allclose(solutions[1], solutions[0], atol=1e-5)


def test_constraint_excess_names_every_bound_and_its_largest_excess():
    model = Quadcopter()
    X = np.zeros((3, 9))
    X[1, 5] = -4.25  # vz 0.25 below its bound
    X[2, 6] = 0.5  # phi on its bound
    X[1, 3:5] = [16.0, 6.0]  # speed sqrt(16^2 + 6^2 + 4.25^2) above 17
    U = np.zeros((2, 4))
    U[0, 0] = model.u_upper[0] + 0.5
    excess = constraint_excess(model, X, U)
    assert set(excess) == {"vz", "phi", "theta", "speed", *model.input_names}
    assert excess["vz"] == pytest.approx(0.25)
    assert excess["phi"] == 0.0 and excess["theta"] == 0.0
    assert excess[model.input_names[0]] == pytest.approx(0.5)
    assert excess["speed"] == pytest.approx(np.sqrt(16**2 + 6**2 + 4.25**2) - 17.0)


@pytest.mark.parametrize("solver", ["osqp", "clarabel"])
@pytest.mark.parametrize(("index", "value", "one_step"), [(5, -5.0, False), (6, 0.6, True)],
                         ids=["vz=-5", "phi=0.6"])
def test_a_broken_state_bound_gives_a_soft_plan_that_returns_inside(solver, index, value,
                                                                   one_step):
    """A quadcopter measured outside |vz| <= 4 or |phi| <= 0.5 (after a gust).

    From vz = -5 the inputs (|a_z| <= 2 m/s^2) bring vz back by at most 0.2 m/s per step: the
    hard QP is infeasible, and the soft plan closes the excess at that rate. The tilt returns
    within one step (its time constant is 0.26 s).
    """
    mpc = _controller("quad", solver)
    x0 = np.zeros(9)
    x0[2] = 10.0
    x0[index] = value
    X, _, plans = _closed_loop(mpc, x0, [0.0, 0.0, 0.0], 12)
    assert plans[0].soft and not any(p.fallback for p in plans)
    excess = np.maximum(np.abs(X[:, index]) - mpc.model.x_upper[index], 0.0)
    inside = int(np.argmax(excess <= TOLERANCE))
    assert inside == (1 if one_step else 5)  # as fast as the inputs allow
    assert np.all(excess[inside:] <= TOLERANCE)
    if not one_step:
        np.testing.assert_allclose(np.diff(excess[:inside + 1]), -0.2, atol=1e-6)
        assert plans[0].state_slack == pytest.approx(0.8, abs=0.01)
        # with hard bounds only, the same state makes the QP infeasible: a fallback
        hard = _controller("quad", solver, state_bounds="hard")
        assert hard.solve(x0, [0.0, 0.0, 0.0]).fallback


@pytest.mark.parametrize(("solver", "settings"), [
    ("clarabel", None),
    ("osqp", {"eps_abs": 1e-7, "eps_rel": 1e-7, "max_iter": 20000, "polishing": True})],
    ids=["clarabel", "osqp-tight"])
@pytest.mark.parametrize("kind", ["boat", "quad"])
def test_the_soft_qp_has_no_slack_where_the_hard_qp_is_feasible(solver, settings, kind):
    """The exact penalty: on the states of a closed loop with active bounds, the soft QP's
    slacks are zero and its plan is the hard QP's."""
    x0, theta = {"boat": ([4.0, -5.0, 1.0, 1.0, 0.5, 0.1], [-2.0, 2.0, 0.0]),
                 "quad": ([0.0, 0.0, 1000.0, 0, 0, 0, 0, 0, 0], [0.0, 0.0, 0.0])}[kind]
    hard = _controller(kind, solver, settings, state_bounds="hard")
    soft = _controller(kind, solver, settings, state_bounds="soft")
    x = np.asarray(x0, dtype=float)
    hard.solve(x, theta)  # the cold start; then real-time steps from the same memory
    for k in range(12):
        x = plant_step(hard.model, x, hard.memory.inputs[0], 0.1 * k, 0.1)
        memory = {"inputs": hard.memory.inputs, "nominal_terminal": hard.memory.nominal_terminal}
        hard.forget(**memory)  # the same cuts (none) and warm start for both
        soft.forget(**memory)
        a, b = hard.solve(x, theta), soft.solve(x, theta)
        assert not a.fallback and not b.fallback and b.soft
        # zero to the solver's accuracy: OSQP's dual tolerance is relative to ||q||, which the
        # weight (above the multipliers, 7.9e4 at z = 1 km) makes large
        assert b.state_slack <= (1e-6 if solver == "clarabel" else 1e-3)
        np.testing.assert_allclose(b.first_input, a.first_input, atol=1e-4)


def test_a_height_floor_below_the_vehicle_gives_a_soft_climb():
    """A per-step bound that the measured state breaks (the descent guard's floor above a
    quadcopter at 0.5 m): a solved soft plan that climbs back above it, never a fallback."""
    mpc = _controller("quad")
    floor = np.full(9, np.nan)
    floor[2] = 1.0
    x = np.zeros(9)
    x[2] = 0.5
    heights = [x[2]]
    for k in range(20):
        plan = mpc.solve(x, [0.0, 0.0, 0.0], x_lower=floor)
        assert not plan.fallback and plan.status.usable
        x = plant_step(mpc.model, x, plan.first_input, 0.1 * k, 0.1)
        heights.append(x[2])
    assert np.all(np.diff(heights[:4]) > 0.0)  # climbing from the first step
    back = int(np.argmax(np.array(heights) >= 1.0 - TOLERANCE))
    assert back > 0 and min(heights[back:]) >= 1.0 - TOLERANCE


def test_the_soft_controller_gets_an_overrides_rows_at_the_same_step():
    """A floor on the height, which the quadcopter's model leaves unbounded, builds rows into
    the hard QP's pattern at its first step and into the soft QP's at that same step, so the
    later step whose hard QP fails (the measured vz beyond its bound) builds nothing."""
    mpc = _controller("quad")
    assert not np.isfinite(mpc.model.x_lower[2])
    floor = np.full(9, np.nan)
    floor[2] = 1.0
    x = np.zeros(9)
    x[2] = 10.0
    assert not mpc.solve(x, [0.0, 0.0, 0.0], x_lower=floor).fallback  # the cold start
    soft = mpc._soft
    assert 2 in mpc.layout.xbox_index and 2 in soft.layout.xbox_index
    layout = soft.layout
    x[5] = -5.0  # beyond |vz| <= 4: the soft QP's step
    plan = mpc.solve(x, [0.0, 0.0, 0.0], x_lower=floor)
    assert plan.soft and not plan.fallback
    assert soft.layout is layout  # not built again at the soft QP's step
    j = int(np.flatnonzero(layout.xbox_index == 2)[0])
    np.testing.assert_array_equal(soft.problem.l[layout.rows_xbox[:, j]], 1.0)  # its floor


def test_the_soft_step_keeps_to_the_time_budget():
    """With ``time_budget_ms`` the soft step gets only what is left of the step's budget: none
    left, the step falls back with ``time_limit`` like a hard one."""
    from ltv_mpc.solvers.base import SolveStatus

    x0 = np.zeros(9)
    x0[2], x0[5] = 10.0, -5.0  # beyond |vz| <= 4: the soft QP's step
    roomy = _controller("quad", time_budget_ms=1e4)
    roomy.solve(x0, [0.0, 0.0, 0.0])  # the cold start has no budget
    plan = roomy.solve(x0, [0.0, 0.0, 0.0])
    assert plan.soft and not plan.fallback
    tight = _controller("quad", time_budget_ms=1e-6)
    tight.solve(x0, [0.0, 0.0, 0.0])
    plan = tight.solve(x0, [0.0, 0.0, 0.0])
    assert plan.fallback and not plan.soft and plan.status is SolveStatus.TIME_LIMIT


def test_the_tightened_rows_and_the_deviations_hold_the_bounds_too():
    """``bound_margin=True`` writes each state bound moved inwards by the backend's primal
    tolerance; with it, and with the QP in deviations, the boat still holds |omega| <= 0.5."""
    tight = _controller("boat", bound_margin=True)
    lay, prob = tight.layout, tight.problem
    j = int(np.flatnonzero(lay.xbox_index == 5)[0])  # omega
    margin = tight.backend.bound_margin(0.5)
    assert margin > 0.0
    np.testing.assert_allclose(prob.u[lay.rows_xbox[:, j]], 0.5 - margin)
    np.testing.assert_allclose(prob.l[lay.rows_xbox[:, j]], -0.5 + margin)
    _, x0, theta, steps, _, _ = CASES["boat"]
    for mpc in (tight, _controller("boat", deviations=True)):
        X, U, plans = _closed_loop(mpc, x0, theta, steps)
        assert max(constraint_excess(mpc.model, X, U).values()) <= TOLERANCE
        assert not any(p.fallback for p in plans)


def test_in_deviations_osqp_plans_1_km_up_keep_the_bound_to_its_tolerance():
    """With the QP in deviations the terminal slack is measured from the reference's own, so
    no row value grows with the distance: OSQP's plans 1 km up keep |vz| <= 4 to about its
    tolerance (``eps_abs + eps_rel |row|`` with rows of order 1), not to 1e-3 of 5 km."""
    mpc = _controller("quad", deviations=True)
    lay, prob = mpc.layout, mpc.problem
    _, x0, theta, _, _, _ = CASES["quad-z1000"]
    _, _, plans = _closed_loop(mpc, x0, theta, 12)
    worst = max(max(constraint_excess(mpc.model, np.asarray(p.states)[1:],
                                      np.asarray(p.inputs)).values()) for p in plans)
    assert worst <= 1e-2
    # the origin is the reference with the least slack at which it meets every terminal row
    o = prob.origin
    rows = lay.A[lay.rows_term] @ o
    finite = np.isfinite(prob.u[lay.rows_term])
    assert finite.sum() >= 1 and o[lay.s_col] > 1e3
    assert np.max(rows[finite] - prob.u[lay.rows_term][finite]) <= 1e-9 * o[lay.s_col]
    # ... and with a slack smaller by 1 % it would not
    o2 = o.copy()
    o2[lay.s_col] *= 0.99
    assert np.max((lay.A[lay.rows_term] @ o2)[finite] - prob.u[lay.rows_term][finite]) > 0.0


def test_the_speed_bound_holds_on_the_plant_from_1_km_with_an_input_saturated():
    """From x = 1 km Clarabel's exact plans put the plant on ``||v|| <= 17`` with the thrust
    and a tilt at their bounds. The correction used to clip its least-norm step to the input
    box, so the saturated input stopped it 4e-5 over the bound; holding that input on its
    bound while the others move brings the next state back inside."""
    model = Quadcopter()
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q_QUAD, R=R_QUAD, solver="clarabel")
    x0 = np.zeros(9)
    x0[[0, 2]] = 1000.0, 5.0
    X, U, plans = _closed_loop(mpc, x0, [0.0, 0.0, 0.0], 40)
    excess = constraint_excess(model, X, U)
    assert max(excess.values()) <= TOLERANCE, excess
    assert not any(p.fallback for p in plans)
    speed = np.linalg.norm(X[:, 3:6], axis=1)
    assert speed.max() >= model.v_max - 1e-3  # the bound is active


def test_a_bounded_step_holds_a_saturated_input_and_moves_the_others():
    """An excess ``g`` to remove with ``J du <= -g``: the least-norm step pushes u_0 through its
    bound, and clipping it leaves half of the excess; holding u_0 on its bound and solving
    again with u_1 removes all of it, inside the box."""
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    J, g = np.array([[-1.0, -1.0]]), np.array([0.6])  # u_0 + u_1 must grow by 0.6

    def excess(v, u):
        return float(np.max(g + J @ (v - u)))

    u = np.array([1.0, 0.0])  # u_0 already on its bound
    clipped = np.clip(u + np.linalg.lstsq(J, -g, rcond=None)[0], lower, upper)
    assert excess(clipped, u) == pytest.approx(0.3)  # half the excess remains
    moved = bounded_step(u, J, g, lower, upper)
    np.testing.assert_allclose(moved, [1.0, 0.6])
    assert excess(moved, u) == pytest.approx(0.0, abs=1e-12)
    # u_0 moves 0.2 before it reaches its bound: u_1 takes only the 0.4 left
    u = np.array([0.8, 0.0])
    np.testing.assert_allclose(bounded_step(u, J, g, lower, upper), [1.0, 0.4])
    # no input can move: the box stops it where it is
    u = np.array([1.0, 1.0])
    np.testing.assert_allclose(bounded_step(u, J, g, lower, upper), [1.0, 1.0])


def test_a_bounded_step_is_never_worse_than_clipping():
    """With several rows the greedy step may over-satisfy one row at another's cost; the
    clipped least-norm step is kept where it leaves less excess (here it removes all of it)."""
    lower, upper = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    u, J, g = np.array([0.9, 0.2]), np.array([[0.0, -2.0], [2.0, -3.0]]), np.array([0.7, 0.1])
    moved = bounded_step(u, J, g, lower, upper)
    assert np.max(g + J @ (moved - u)) <= 1e-12
    rng = np.random.default_rng(0)
    for _ in range(2000):
        nu, r = int(rng.integers(1, 5)), int(rng.integers(1, 4))
        lo, hi = -np.ones(nu), np.ones(nu)
        u, J, g = rng.uniform(-1, 1, nu), rng.normal(size=(r, nu)), rng.uniform(0, 1.5, r)
        v = bounded_step(u, J, g, lo, hi)
        c = np.clip(u + np.linalg.lstsq(J, -g, rcond=None)[0], lo, hi)
        assert np.all(v >= lo) and np.all(v <= hi)
        assert np.max(g + J @ (v - u)) <= np.max(g + J @ (c - u)) + 1e-12


def _terminal_rows_met_by(lay, prob, origin):
    """Largest ``A_term origin - u_term`` over the finite terminal rows."""
    rows = lay.A[lay.rows_term] @ origin
    finite = np.isfinite(prob.u[lay.rows_term])
    assert finite.sum() >= 1
    return float(np.max(rows[finite] - prob.u[lay.rows_term][finite]))


def test_in_deviations_the_polytope_slack_is_measured_from_the_least_the_reference_needs():
    model = Quadcopter()
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q_QUAD, R=R_QUAD, terminal="polytope",
              options={"deviations": True}, **fast_ingredients(model, Q_QUAD, R_QUAD, 0.196))
    _, x0, theta, _, _, _ = CASES["quad-z1000"]
    _closed_loop(mpc, x0, theta, 2)
    lay, prob = mpc.layout, mpc.problem
    o = prob.origin
    assert o[lay.s_col] > 1e2  # far from the set: the reference needs a large slack
    assert _terminal_rows_met_by(lay, prob, o) <= 1e-9 * o[lay.s_col]
    o2 = o.copy()
    o2[lay.s_col] *= 0.99
    assert _terminal_rows_met_by(lay, prob, o2) > 0.0  # the least: any smaller breaks a row


def test_in_deviations_the_cone_slack_stays_measured_from_zero():
    """The exact cone (Clarabel) keeps the slack's origin at 0 (``ExactCone.shift_slack``)."""
    pytest.importorskip("clarabel")
    mpc = _controller("quad", "clarabel", deviations=True)
    _, x0, theta, _, _, _ = CASES["quad-z1000"]
    _closed_loop(mpc, x0, theta, 2)
    assert mpc.problem.shifted and mpc.problem.origin[mpc.layout.s_col] == 0.0
    assert np.any(mpc.problem.origin[mpc.layout.x_cols[-1]] != 0.0)  # the states are shifted


def test_the_soft_qp_is_set_up_with_the_controller_not_at_the_step_that_needs_it(monkeypatch):
    """Under ``state_bounds="recover"`` the soft QP's controller exists from construction: the
    real-time step whose measured state breaks a bound builds no controller (a build would
    fall inside that step)."""
    mpc = _controller("quad")
    x0 = np.zeros(9)
    x0[2], x0[5] = 10.0, -3.0
    assert not mpc.solve(x0, [0.0, 0.0, 0.0]).soft  # the cold start, inside |vz| <= 4
    built = []
    original = MPC.__init__

    def counting(self, *args, **kwargs):
        built.append(kwargs.get("options"))
        original(self, *args, **kwargs)

    monkeypatch.setattr(MPC, "__init__", counting)
    x0[5] = -5.0
    plan = mpc.solve(x0, [0.0, 0.0, 0.0])
    assert plan.soft and not plan.fallback and built == []
    monkeypatch.undo()
    assert _controller("quad", state_bounds="hard")._soft is None
