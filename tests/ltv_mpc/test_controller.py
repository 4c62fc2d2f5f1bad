"""The MPC: LQR anchor, backend agreement, closed loop on the nonlinear plants, cold start."""

from __future__ import annotations

import control
import numpy as np
import pytest

from ltv_mpc import MPC, ConfigError, MPCOptions, SolverNotFound, available_backends
from ltv_mpc.discretize import linearize, rollout
from terminal_sets import discrete_riccati_weight


def test_unconstrained_first_input_equals_dlqr(boat_setup):
    model, Q, R, _ = boat_setup
    dt = 0.1
    P, K = discrete_riccati_weight(model, Q, R, dt)
    mpc = MPC(model, horizon=2.0, dt=dt, Q=Q, R=R, terminal="none", terminal_weight=P,
              terminal_gain=K, alpha=1.0, solver="clarabel",
              options={"cold_start_proximal": 0.0})
    x0 = 1e-4 * np.array([1.0, -2.0, 0.5, 0.3, -0.2, 0.1])
    plan = mpc.solve(x0, np.zeros(3))
    # independent check: python-control's dlqr of the same RK4 linearization
    Ad, Bd, _ = linearize(model, np.zeros((1, 6)), np.zeros((1, 3)), dt)
    K_ref, _, _ = control.dlqr(Ad[0], Bd[0], dt * Q, dt * R)
    np.testing.assert_allclose(plan.first_input, -K_ref @ x0, rtol=1e-4, atol=1e-10)


def mid_flight_problem(model):
    x = np.zeros(model.nx)
    x[:2] = [2.0, 1.0]
    return x, np.array([-0.5, -0.3, 0.0])


BACKENDS = [b for b in available_backends() if b not in ("osqp_qpsolvers",)]


@pytest.mark.parametrize("terminal", ["polytope", "none"])
def test_every_backend_gives_the_same_first_input(quad_setup, terminal):
    model, Q, R, extra = quad_setup
    x0, theta = mid_flight_problem(model)
    x0[2] = 1.0
    inputs = {}
    for name in BACKENDS:
        settings = {"eps_abs": 1e-7, "eps_rel": 1e-7, "polishing": True} if "osqp" in name else None
        mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, terminal=terminal, solver=name,
                  solver_settings=settings, options={"cold_start_iterations": 1}, **extra)
        plan = mpc.solve(x0, theta)
        assert plan.status.usable, (name, plan.status)
        inputs[name] = plan.first_input
    ref = inputs["clarabel"]
    span = model.u_upper - model.u_lower
    for name, u in inputs.items():
        assert np.max(np.abs(u - ref) / span) < 2e-3, (name, u, ref)
    assert len(inputs) >= 4


def test_unknown_and_missing_solvers_are_clear_errors(quad_setup):
    model, Q, R, extra = quad_setup
    with pytest.raises(SolverNotFound, match="expected one of"):
        MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="nope", **extra)
    with pytest.raises(ConfigError, match="horizon"):
        MPC(model, horizon=3.05, dt=0.1, Q=Q, R=R, **extra)
    with pytest.raises(ConfigError, match="Q"):
        MPC(model, horizon=3.0, dt=0.1, Q=-np.ones(9), R=R, **extra)
    with pytest.raises(ConfigError, match="terminal"):
        MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, terminal="box", **extra)


def closed_loop(model, Q, R, extra, x0, theta, seconds, solver="osqp", terminal="ellipsoid",
                solver_settings=None):
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, terminal=terminal,
              solver_settings=solver_settings, **extra)
    x = x0.copy()
    X, U, plans = [x], [], []
    for _ in range(round(seconds / 0.1)):
        plan = mpc.solve(x, theta)
        plans.append(plan)
        U.append(plan.first_input)
        # the plant: the nonlinear model with 10 RK4 substeps per sample (zero-order hold)
        x = rollout(model, x, np.tile(plan.first_input, (10, 1)), 0.01)[-1]
        X.append(x)
    return np.array(X), np.array(U), plans


def assert_constraints(model, X, U, tol=1e-3):
    assert np.all(model.u_lower - 1e-9 <= U) and np.all(model.u_upper + 1e-9 >= U)
    assert np.all(model.x_lower - tol <= X) and np.all(model.x_upper + tol >= X)
    for con in model.norm_constraints:
        assert np.all(np.linalg.norm(X[:, list(con.indices)], axis=1) <= con.bound + tol)


@pytest.mark.slow
def test_closed_loop_quadcopter_and_boat_reach_the_target(quad_setup, boat_setup):
    theta = np.zeros(3)
    for (model, Q, R, extra), start in ((quad_setup, [4.0, 2.0, 5.0]),
                                         (boat_setup, [-3.0, -1.5])):
        x0 = np.zeros(model.nx)
        x0[: len(start)] = start
        X, U, plans = closed_loop(model, Q, R, extra, x0, theta, 20.0)
        err = np.linalg.norm(X @ model.C.T - theta, axis=1)
        reached = np.flatnonzero(err < 0.1)
        assert reached.size and reached[0] * 0.1 < 20.0, model.kind
        assert np.all(err[reached[0]:] < 0.1), model.kind  # and it stays there
        assert_constraints(model, X, U)
        assert not any(p.fallback for p in plans)
        assert max(p.prediction_gap for p in plans[reached[0]:]) < 1e-2


def test_boat_runs_its_tuned_osqp_settings_and_they_leave_the_closed_loop_unchanged(
        quad_setup, boat_setup):
    """The boat's OSQP defaults are its tuned settings (the caller's override them, the
    quadcopter keeps the generic ones), and its closed loop with them is the closed loop with
    the generic settings to within OSQP's tolerances: same trajectory to millimetres, same cost
    to 0.1 %, every constraint held."""
    from ltv_mpc.solvers.osqp_ import DEFAULT_SETTINGS

    model, Q, R, extra = boat_setup
    tuned = type(model).solver_settings["osqp"]
    assert tuned and all(DEFAULT_SETTINGS[k] != v for k, v in tuned.items())
    assert MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="osqp", **extra).backend.settings == {
        **DEFAULT_SETTINGS, **tuned}
    mine = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="osqp", solver_settings={"scaling": 1},
               **extra)
    assert mine.backend.settings == {**DEFAULT_SETTINGS, **tuned, "scaling": 1}
    qm, qQ, qR, qextra = quad_setup
    assert MPC(qm, horizon=3.0, dt=0.1, Q=qQ, R=qR, solver="osqp",
               **qextra).backend.settings == DEFAULT_SETTINGS
    # the hybrid's OSQP runs the boat's tuned settings too
    hybrid = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="osqp_ipm", **extra).backend.settings
    assert all(hybrid[k] == v for k, v in type(model).solver_settings["osqp_ipm"].items())
    assert dict(type(model).solver_settings["osqp_ipm"]) == dict(tuned)

    x0 = np.zeros(model.nx)
    x0[:2] = [-3.0, -1.5]
    theta = np.zeros(3)
    generic = {k: DEFAULT_SETTINGS[k] for k in tuned}
    runs = {name: closed_loop(model, Q, R, extra, x0, theta, 8.0, solver_settings=settings)
            for name, settings in (("tuned", None), ("generic", generic))}
    iterations = {name: sum(p.iterations for p in plans) for name, (_, _, plans) in runs.items()}
    assert iterations["tuned"] != iterations["generic"]  # the settings did change the solver
    x_bar, u_bar = model.steady_state(theta)

    def cost(X, U):
        dX, dU = X[:-1] - x_bar, U - u_bar
        return 0.1 * float(np.einsum("ki,ij,kj->", dX, Q, dX) + np.einsum("ki,ij,kj->", dU, R, dU))

    (Xt, Ut, pt), (Xg, Ug, _) = runs["tuned"], runs["generic"]
    assert np.max(np.abs(Xt[:, :2] - Xg[:, :2])) < 5e-3
    assert abs(cost(Xt, Ut) - cost(Xg, Ug)) <= 1e-3 * cost(Xg, Ug)
    assert_constraints(model, Xt, Ut)
    assert not any(p.fallback for p in pt)
    assert np.linalg.norm(Xt[-1] @ model.C.T - theta) < 0.1


def test_cold_start_converges(quad_setup):
    model, Q, R, extra = quad_setup
    x0 = np.zeros(9)
    x0[:3] = [4.0, 2.0, 5.0]
    theta = np.array([-0.67, -0.33, 0.0])
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="clarabel", **extra)
    plan = mpc.solve(x0, theta)
    # stopping before the iteration cap means the SQP step (max |u_new - u_ref| relative to the
    # input range) fell below cold_start_tolerance together with the prediction gap
    assert plan.sqp_iterations < mpc.options.cold_start_iterations
    assert plan.prediction_gap < mpc.options.gap_tolerance
    # the t0 terminal set is out of reach (5 m up, 3 s): reported, not hidden
    assert not plan.terminal.hard_satisfied and plan.terminal.slack > 0
    assert plan.terminal.miss == pytest.approx(plan.terminal.slack, abs=1e-3)


def test_cutting_planes_match_the_exact_cone(quad_setup):
    model, Q, R, extra = quad_setup
    x0, theta = mid_flight_problem(model)
    x0[2] = 0.5
    plans = {}
    for solver in ("osqp", "clarabel"):
        mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, **extra)
        for _ in range(3):  # converge the real-time iteration at a fixed state
            plan = mpc.solve(x0, theta)
        plans[solver] = plan
    a, b = plans["osqp"], plans["clarabel"]
    assert a.terminal.hard_satisfied and b.terminal.hard_satisfied
    assert a.terminal.distance <= a.terminal.alpha * (1 + 0.01)
    np.testing.assert_allclose(a.first_input, b.first_input, atol=0.02)
    assert a.cost == pytest.approx(b.cost, rel=0.01)


KNOWN_FAILURES = {("highs", "polytope"): "returns no solution in the cold-start SQP"}


@pytest.mark.parametrize("terminal", ["ellipsoid", "polytope"])
def test_terminal_constraint_holds_on_every_backend_when_feasible(quad_setup, terminal):
    model, Q, R, extra = quad_setup
    x0 = np.zeros(9)
    x0[:3] = [-0.2, -0.1, 0.4]  # close to theta: the terminal set is reachable
    theta = np.array([-0.5, -0.3, 0.0])
    for name in BACKENDS:
        mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, terminal=terminal, solver=name, **extra)
        plan = mpc.solve(x0, theta)
        if (name, terminal) in KNOWN_FAILURES:
            # Known defects, kept visible: these solvers (through qpsolvers) fail on this
            # feasible QP, which Clarabel, OSQP and PIQP solve; the controller turns that into a
            # fallback, never a crash. If one starts passing, this assertion says so.
            assert plan.fallback and not plan.status.usable, (name, "now works: drop it")
            continue
        assert plan.status.usable, (name, plan.status)
        t = plan.terminal
        # the exact penalty leaves no slack beyond the solver's tolerance (ADMM at eps_rel 1e-3
        # returns a few 1e-4): within the cut tolerance of the radius
        assert t.hard_satisfied and t.slack <= mpc.options.cut_tolerance * t.alpha, (name, t)
        assert t.distance <= t.alpha * (1 + mpc.options.cut_tolerance) + 1e-5, (name, t)


@pytest.mark.parametrize("delegate", [False, True])
def test_out_of_reach_steps_on_osqp_or_on_the_conic_delegate(quad_setup, delegate):
    """From 5 m up the terminal set is out of reach for the first steps (positive slack).

    By default OSQP takes those steps itself; with ``delegate_out_of_reach`` they go to the
    Clarabel delegate, and the plans say so, until the set is reachable again.
    """
    model, Q, R, extra = quad_setup
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, **extra,
              options={"delegate_out_of_reach": delegate})
    x = np.zeros(9)
    x[:3] = [4.0, 2.0, 5.0]
    theta = np.zeros(3)
    plans = []
    for _ in range(12):
        plans.append(mpc.solve(x, theta))
        x = rollout(model, x, plans[-1].inputs[:1], 0.1)[1]
    assert plans[0].terminal.slack > 0.0  # out of reach at t0
    out_of_reach = [k for k in range(1, 12) if plans[k - 1].terminal.slack
                    > mpc.options.cut_tolerance * mpc.alpha_bar]
    assert out_of_reach, "the set should stay out of reach after the cold start"
    for k in range(1, 12):
        expected = "clarabel" if (delegate and k in out_of_reach) else mpc.solver
        assert plans[k].solver == expected, (k, plans[k].solver)
        assert not plans[k].fallback
    # reachable again: the slack is zero to the solver's tolerance and the hard set holds
    last = plans[-1].terminal
    assert last.slack <= mpc.options.cut_tolerance * mpc.alpha_bar and last.hard_satisfied


def test_option_flags_must_be_booleans():
    with pytest.raises(ConfigError, match="delegate_out_of_reach"):
        MPCOptions(delegate_out_of_reach="yes")


@pytest.mark.parametrize(("which", "solver"), [("quad", "osqp"), ("quad", "clarabel"),
                                               ("boat", "osqp")])
def test_reset_gives_the_plans_of_a_new_controller(quad_setup, boat_setup, which, solver):
    """``reset()`` forgets everything, the solver's adapted state included.

    OSQP adapts its step size ``rho`` from solve to solve and Clarabel equilibrates its data at
    set-up; a controller that kept either after ``reset()`` would plan differently from a new
    one. Ten closed-loop steps (the quadcopter from 5 m up: out of reach, then cuts) after a
    first run and a reset must give bit for bit the plans of a new controller.
    """
    model, Q, R, extra = quad_setup if which == "quad" else boat_setup

    def run(mpc):
        x = np.zeros(model.nx)
        x[:3] = [4.0, 2.0, 5.0] if which == "quad" else [-3.0, -1.5, 0.0]
        plans = []
        for _ in range(10):
            plans.append(mpc.solve(x, np.zeros(3)))
            x = rollout(model, x, plans[-1].inputs[:1], 0.1)[1]
        return plans

    used = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, **extra)
    run(used)
    used.reset()
    again = run(used)
    new = run(MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver, **extra))
    for k, (a, b) in enumerate(zip(again, new, strict=True)):
        assert a.iterations == b.iterations, (k, a.iterations, b.iterations)
        np.testing.assert_array_equal(a.inputs, b.inputs, err_msg=f"step {k}")


# -- every bad argument of the Python API is the package's own one-line error ---------------------
def _quad_kwargs(quad_setup):
    model, Q, R, extra = quad_setup
    return model, {"horizon": 3.0, "dt": 0.1, "Q": Q, "R": R, **extra}


BAD_ARGUMENTS = [
    ("horizon", "3", "horizon"),
    ("horizon", True, "horizon"),
    ("horizon", 1e9, "horizon"),
    ("dt", complex(0.1, 1.0), "dt"),
    ("Q", "30 30 6", "Q"),
    ("Q", [[1.0, 2.0], [3.0]], "Q"),
    ("Q", np.ones(9) * (1 + 1j), "complex"),
    ("Q", np.ones(9) * 1e300, "Q"),
    ("Q", np.ones(9) * 1e-300, "Q"),
    ("R", [True, True, True, True], "R"),
    ("alpha", 1e300, "alpha"),
    ("alpha", "0.2", "alpha"),
    ("terminal", ["ellipsoid"], "terminal"),
    ("solver_settings", {"eps_abs": -1}, r"solver_settings\['eps_abs'\]"),
    ("solver_settings", {"max_iter": "many"}, "max_iter"),
    ("solver_settings", [("eps_abs", 1e-3)], "solver_settings"),
    ("solver_settings", "fast", "solver_settings"),
    ("options", 3, "options"),
    ("options", {"trust_region": "0.25"}, "trust_region"),
]


@pytest.mark.parametrize(("field", "value", "match"), BAD_ARGUMENTS)
def test_bad_constructor_arguments_are_one_line_config_errors(quad_setup, field, value, match):
    model, kwargs = _quad_kwargs(quad_setup)
    kwargs[field] = value
    with pytest.raises(ConfigError, match=match) as info:
        MPC(model, **kwargs)
    assert "\n" not in str(info.value) and len(str(info.value)) < 300


@pytest.mark.skipif("daqp" not in available_backends(), reason="daqp not installed")
def test_a_setting_a_qpsolvers_backend_refuses_is_a_config_error_at_set_up(boat_setup):
    model, Q, R, extra = boat_setup
    with pytest.raises(ConfigError, match=r"solver_settings\['foo'\].*daqp"):
        MPC(model, horizon=1.0, dt=0.1, Q=Q, R=R, solver="daqp", terminal="polytope",
            solver_settings={"foo": 1}, **extra)


@pytest.mark.parametrize(("solver", "expected"), [("piqp", "one of piqp's settings: "),
                                                   ("highs", "a HiGHS option name")])
def test_a_setting_a_qpsolvers_backend_would_drop_unread_is_a_config_error(boat_setup, solver,
                                                                           expected):
    """qpsolvers gives PIQP and HiGHS an unknown setting without a word (PIQP warns only when
    verbose, HiGHS returns an error status): the backend names it at set-up; a known one
    passes."""
    if solver not in available_backends():
        pytest.skip(f"{solver} not installed")
    model, Q, R, extra = boat_setup
    with pytest.raises(ConfigError, match=f"solver_settings key: got 'eps_abss', expected "
                                          f"{expected}") as info:
        MPC(model, horizon=1.0, dt=0.1, Q=Q, R=R, solver=solver, terminal="polytope",
            solver_settings={"eps_abss": 1e-6}, **extra)
    assert "\n" not in str(info.value)
    known = {"piqp": {"eps_abs": 1e-6}, "highs": {"time_limit": 10.0}}[solver]
    MPC(model, horizon=1.0, dt=0.1, Q=Q, R=R, solver=solver, terminal="polytope",
        solver_settings=known, **extra)


@pytest.fixture(scope="module")
def quad_mpc(quad_setup):
    model, kwargs = _quad_kwargs(quad_setup)
    return MPC(model, **kwargs)


BAD_SOLVE_ARGUMENTS = [
    ("x0", "0 0 5", "x0"),
    ("x0", [[0.0] * 9, [0.0]], "x0"),
    ("x0", np.zeros(9, dtype=complex), "complex"),
    ("theta", [1j, 0, 0], "complex"),
    ("theta", ["a", 0, 0], "theta"),
    ("alpha", 1e300, "alpha"),
    ("alpha", True, "alpha"),
]


@pytest.mark.parametrize(("field", "value", "match"), BAD_SOLVE_ARGUMENTS)
def test_bad_solve_arguments_are_config_errors(quad_mpc, field, value, match):
    args = {"x0": np.r_[4.0, 2.0, 5.0, np.zeros(6)], "theta": np.zeros(3), "alpha": None}
    args[field] = value
    with pytest.raises(ConfigError, match=match):
        quad_mpc.solve(args["x0"], args["theta"], alpha=args["alpha"])


def test_a_boat_theta_with_a_height_is_refused_and_without_one_solves(boat_setup):
    model, Q, R, extra = boat_setup
    mpc = MPC(model, horizon=1.0, dt=0.1, Q=Q, R=R, terminal="none", **extra)
    with pytest.raises(ConfigError, match=r"theta.*boat can hold at rest.*\[1\.0, 2\.0, 0\.0\]"):
        mpc.solve(np.zeros(6), [1.0, 2.0, 0.5])
    plan = mpc.solve(np.zeros(6), [1.0, 2.0, 0.0])
    assert plan.status.usable and plan.first_input[0] > 0  # pushed towards x = 1


# -- the registry, its install hints and the model's solver settings ------------------------------
def test_registering_a_backend_first_keeps_the_built_ins():
    """In a new interpreter, a user's register() before any look-up loses no built-in."""
    import subprocess
    import sys

    code = ("from ltv_mpc.solvers import BackendInfo, known_backends, make_backend, register\n"
            "register(BackendInfo(name='mine', factory=lambda n, s: make_backend('osqp', s),\n"
            "                     module='osqp', extra=None, conic=False))\n"
            "names = set(known_backends())\n"
            "assert {'mine', 'osqp', 'clarabel', 'piqp'} <= names, names\n"
            "assert make_backend('mine').name == 'osqp'\n")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_every_install_hint_names_an_extra_of_pyproject_or_a_plain_package():
    import tomllib
    from pathlib import Path

    from ltv_mpc.solvers import registry

    root = Path(__file__).resolve().parents[2]
    extras = tomllib.loads((root / "pyproject.toml").read_text())["project"][
        "optional-dependencies"]
    assert registry.ALL_SOLVERS_EXTRA in extras
    for name, info in registry._REGISTRY.items():
        hint = info.install_hint
        if info.extra is not None:
            assert info.extra in extras, (name, hint)
            assert hint == f"pip install 'ltv-mpc[{info.extra}]'"
            # the extra installs the module the backend imports
            wanted = info.package or info.module
            assert any(req.split(">")[0].split("=")[0].replace("-", "_") in
                       (wanted, info.module) for req in extras[info.extra]), (name, hint)
        else:
            assert hint == f"pip install {info.package or info.module}", name


def test_a_missing_solver_names_its_extra(monkeypatch):
    import importlib.util

    from ltv_mpc.solvers import backend_info

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("piqp", "gurobipy") else real(name, *a))
    with pytest.raises(SolverNotFound, match=r"pip install 'ltv-mpc\[piqp\]'"):
        backend_info("piqp")
    with pytest.raises(SolverNotFound, match=r"pip install gurobipy$"):
        backend_info("gurobi")
    with pytest.raises(SolverNotFound, match=r"pip install 'ltv-mpc\[solvers\]'"):
        backend_info("nope")


def test_make_backend_merges_defaults_then_the_models_settings_then_the_callers():
    from ltv_mpc import Boat, Quadcopter
    from ltv_mpc.solvers import make_backend, model_settings
    from ltv_mpc.solvers.osqp_ import DEFAULT_SETTINGS

    assert model_settings("osqp", Boat) == {"scaling": 0}
    assert model_settings("clarabel", Boat()) == {} == model_settings("osqp", Quadcopter)
    merged = make_backend("osqp", {"max_iter": 7}, model=Boat()).settings
    assert merged == {**DEFAULT_SETTINGS, "scaling": 0, "max_iter": 7}
    assert make_backend("osqp", {"scaling": 1}, model=Boat).settings["scaling"] == 1


# -- layers: the models do not pull the controller in -------------------------------------------
def test_importing_the_models_or_terminal_sets_does_not_import_the_controller():
    import subprocess
    import sys

    code = ("import sys, ltv_mpc.models, terminal_sets; "
            "assert 'ltv_mpc.controller' not in sys.modules, 'controller imported'; "
            "from ltv_mpc import MPC; assert 'ltv_mpc.controller' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_the_compiled_cost_of_a_plan_is_the_papers_cost(quad_mpc):
    from ltv_mpc import paper_cost

    mpc = quad_mpc
    mpc.reset()
    plan = mpc.solve(np.r_[4.0, 2.0, 5.0, np.zeros(6)], np.zeros(3))
    expected = paper_cost(plan.nominal_states, plan.inputs, plan.x_bar, plan.u_bar, mpc.Q,
                          mpc.R, mpc.P_terminal, mpc.dt)
    assert plan.cost == pytest.approx(expected, rel=1e-12)
    # a closed loop: a steady state per step and no terminal term, the sum of its stages
    rng = np.random.default_rng(3)
    X, U = rng.normal(size=(6, mpc.model.nx)), rng.normal(size=(5, mpc.model.nu))
    thetas = rng.normal(size=(6, 3))
    x_bars, u_bars = thetas @ mpc.model.H_x.T, thetas[:5] @ mpc.model.H_u.T
    stages = sum(mpc.dt * ((X[k] - x_bars[k]) @ mpc.Q @ (X[k] - x_bars[k])
                           + (U[k] - u_bars[k]) @ mpc.R @ (U[k] - u_bars[k])) for k in range(5))
    assert paper_cost(X, U, x_bars, u_bars, mpc.Q, mpc.R, None, mpc.dt) == pytest.approx(
        stages, rel=1e-12)


def test_each_terminal_mode_has_its_implementation(quad_setup):
    from ltv_mpc.controller import CuttingPlanes, ExactCone, InnerPolytope, NoTerminal

    model, kwargs = _quad_kwargs(quad_setup)
    kwargs["horizon"] = 1.0
    cases = [("none", "osqp", NoTerminal), ("polytope", "osqp", InnerPolytope),
             ("ellipsoid", "clarabel", ExactCone), ("ellipsoid", "osqp", CuttingPlanes)]
    for terminal, solver, cls in cases:
        mpc = MPC(model, terminal=terminal, solver=solver, **kwargs)
        assert type(mpc.terminal_constraint) is cls
        assert mpc.layout.terminal_rows == cls.rows
        plan = mpc.solve(np.r_[0.5, 0.2, 1.0, np.zeros(6)], np.zeros(3))
        assert plan.status.usable and plan.terminal.mode == terminal
        assert (plan.terminal.cuts > 0) == (cls is CuttingPlanes)


# -- a model whose linearization at rest is not stabilizable: a unicycle --------------------------
def unicycle_rhs(x, u, p, out):
    """``x = [px, py, psi]``, ``u = [v, omega]``: the unicycle."""
    out[0] = u[0] * np.cos(x[2])
    out[1] = u[0] * np.sin(x[2])
    out[2] = u[1]


def unicycle_jac(x, u, p, A, B):
    A[0, 2] = -u[0] * np.sin(x[2])
    A[1, 2] = u[0] * np.cos(x[2])
    B[0, 0] = np.cos(x[2])
    B[1, 0] = np.sin(x[2])
    B[2, 1] = 1.0


def _unicycle_class():
    from dataclasses import dataclass
    from typing import ClassVar

    from numba import njit

    from ltv_mpc import Model

    @dataclass(frozen=True, kw_only=True)
    class Unicycle(Model):
        kind: ClassVar[str] = "unicycle"
        role: ClassVar[str] = "platform"
        label: ClassVar[str] = "unicycle"
        disturbance_channels: ClassVar[tuple[int, ...]] = ()
        state_names: ClassVar[tuple[str, ...]] = ("px", "py", "psi")
        input_names: ClassVar[tuple[str, ...]] = ("v", "omega")
        rhs_kernel = staticmethod(unicycle_rhs)
        jac_kernel = staticmethod(unicycle_jac)
        rhs_compiled = njit(unicycle_rhs)
        jac_compiled = njit(unicycle_jac)

        def parameter_vector(self):
            return np.zeros(1)

        @property
        def C(self):
            return np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0]])

        @property
        def H_x(self):
            return np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0]])

        @property
        def H_u(self):
            return np.zeros((2, 3))

        @property
        def x_lower(self):
            return np.full(3, -np.inf)

        @property
        def x_upper(self):
            return np.full(3, np.inf)

        @property
        def u_lower(self):
            return np.array([-1.0, -1.0])

        @property
        def u_upper(self):
            return np.array([1.0, 1.0])

    return Unicycle


def test_an_unstabilizable_model_refuses_a_terminal_set_and_runs_without_one():
    from terminal_sets import stabilizability

    model = _unicycle_class()()
    check = stabilizability(model, 0.1)
    assert not check.stabilizable  # at rest the inputs cannot move it sideways
    kwargs = {"horizon": 1.0, "dt": 0.1, "Q": [1.0, 1.0, 0.1], "R": [1.0, 1.0]}
    for terminal in ("ellipsoid", "polytope"):
        with pytest.raises(ConfigError, match=r"not stabilizable.*terminal=\"none\"") as info:
            MPC(model, terminal=terminal, **kwargs)
        assert "\n" not in str(info.value)
    mpc = MPC(model, terminal="none", **kwargs)
    plan = mpc.solve(np.array([-1.0, 0.0, 0.0]), np.zeros(3))
    assert plan.status.usable and not plan.fallback
    assert plan.first_input[0] > 0.1  # drives forwards, towards the origin
    np.testing.assert_array_equal(mpc.P_terminal, np.diag([1.0, 1.0, 0.1]))
