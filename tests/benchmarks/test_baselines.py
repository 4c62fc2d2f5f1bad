"""The baselines solve the same problem as the LTV-MPC: same equations, same optimum."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

ca = pytest.importorskip("casadi")
pytest.importorskip("qpmpc")
pytest.importorskip("daqp")

from ltv_mpc import MPC, Boat, Model, Quadcopter  # noqa: E402
from ltv_mpc.discretize import rk4_step, rollout  # noqa: E402
from sim.bench.baselines import (  # noqa: E402
    BaselinePlan,
    IpoptNMPC,
    QpmpcLTV,
    baseline_available,
    casadi_dynamics,
    casadi_rk4,
    closed_loop,
)
from terminal_sets import (  # noqa: E402
    kappa_bound,
    lqr_gain,
    lyapunov_weight,
    p_norm,
    steady_state_linearization,
)

HORIZON, DT = 3.0, 0.1
THETA = np.array([-0.67, -0.33, 0.0])


@dataclass(frozen=True)
class Case:
    """A model with the paper's weights, a terminal weight and radius."""

    model: Model
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    alpha: float

    @property
    def u_range(self) -> np.ndarray:
        return self.model.u_upper - self.model.u_lower

    def start(self, offset: list[float]) -> np.ndarray:
        """The steady state of THETA with the first position coordinates offset, at rest."""
        x_bar, _ = self.model.steady_state(THETA)
        x0 = x_bar.copy()
        x0[: len(offset)] += offset
        return x0


def make_case(model: Model, q_diag: list[float], alpha: float) -> Case:
    Q, R = np.diag(q_diag), np.eye(model.nu)
    A, B = steady_state_linearization(model)
    K = lqr_gain(model, Q, R)
    P = lyapunov_weight(A, B, K, Q, R, 0.9 * kappa_bound(A, B, K))
    return Case(model=model, Q=Q, R=R, K=K, P=P, alpha=alpha)


CASES = {
    "quadcopter": make_case(Quadcopter(), [30, 30, 6, 1, 1, 1, 1, 1, 1], 0.2064),
    "boat": make_case(Boat(), [5, 5, 1, 1, 1, 1], 0.7129),
}
EASY_OFFSET = {"quadcopter": [0.2, 0.2, 0.2], "boat": [0.2, 0.2, 0.3]}  # boat: psi 0.3 rad


@pytest.fixture(scope="module")
def ipopt() -> dict[str, IpoptNMPC]:
    return {name: IpoptNMPC(c.model, horizon=HORIZON, dt=DT, Q=c.Q, R=c.R, P=c.P, alpha=c.alpha)
            for name, c in CASES.items()}


def cold_solve(nmpc: IpoptNMPC, x0: np.ndarray) -> BaselinePlan:
    nmpc.reset()
    plan = nmpc.solve(x0, THETA)
    assert plan.success, plan.status
    return plan


def within(values: np.ndarray, lower: np.ndarray, upper: np.ndarray, tol: float) -> bool:
    """Whether every row of ``values`` lies in the box ``[lower, upper]`` up to ``tol``."""
    return bool(np.all(values - lower >= -tol) and np.all(upper - values >= -tol))


def test_baseline_available() -> None:
    ok, reason = baseline_available()
    assert ok and reason == ""


@pytest.mark.parametrize("name", sorted(CASES))
def test_casadi_model_is_the_model_kernel(name: str) -> None:
    model = CASES[name].model
    rng = np.random.default_rng(7)
    X = rng.uniform(-1.0, 1.0, (40, model.nx)) * np.array([10.0] * 3 + [1.0] * (model.nx - 3))
    U = rng.uniform(model.u_lower, model.u_upper, (40, model.nu))
    mode = ca.GlobalOptions.getNumpyMode()
    f = casadi_dynamics(model)
    F = casadi_rk4(model, DT)
    assert ca.GlobalOptions.getNumpyMode() == mode  # the tracing leaves casadi's mode alone
    for x, u in zip(X, U, strict=True):
        np.testing.assert_allclose(np.asarray(f(x, u)).ravel(), model.f(x, u), rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(F(x, u)).ravel(), rk4_step(model, x, u, DT),
                                   rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", sorted(CASES))
def test_ipopt_easy_case_is_a_feasible_rk4_trajectory(name: str, ipopt) -> None:
    case, model = CASES[name], CASES[name].model
    x0 = case.start(EASY_OFFSET[name])
    plan = cold_solve(ipopt[name], x0)
    X, U = plan.states, plan.inputs
    np.testing.assert_allclose(X[0], x0)
    np.testing.assert_allclose(rollout(model, x0, U, DT), X, rtol=0, atol=1e-8)
    tol = 1e-7
    assert within(U, model.u_lower, model.u_upper, tol)
    assert within(X[1:], model.x_lower, model.x_upper, tol)
    for nc in model.norm_constraints:
        assert np.all(np.linalg.norm(X[1:, list(nc.indices)], axis=1) <= nc.bound + tol)
    x_bar, _ = model.steady_state(THETA)
    assert float(p_norm(X[-1] - x_bar, case.P)) <= case.alpha + tol
    assert plan.slack < 1e-8
    assert plan.first_input.shape == (model.nu,) and U.shape == (30, model.nu)


@pytest.mark.parametrize("name", sorted(CASES))
def test_ipopt_equals_qpmpc_gauss_newton_fixed_point(name: str, ipopt) -> None:
    """qpmpc iterated at the same x0 converges to IPOPT's optimum; one linearization does not.

    qpmpc has neither the speed norm nor the terminal ellipsoid: the case is chosen so that both
    are inactive at IPOPT's optimum (checked), while the input box is active (the tilt commands
    saturate), so the comparison covers the cost, the dynamics and the bounds.
    """
    case, model = CASES[name], CASES[name].model
    x0 = case.start(EASY_OFFSET[name])
    reference = cold_solve(ipopt[name], x0)
    x_bar, _ = model.steady_state(THETA)
    assert float(p_norm(reference.states[-1] - x_bar, case.P)) < 0.5 * case.alpha
    for nc in model.norm_constraints:
        assert np.max(np.linalg.norm(reference.states[:, list(nc.indices)], axis=1)) < nc.bound
    errors = {}
    for rounds in (1, 6):
        qp = QpmpcLTV(model, horizon=HORIZON, dt=DT, Q=case.Q, R=case.R, P=case.P,
                      sqp_iterations=rounds)
        plan = qp.solve(x0, THETA)
        assert plan.success and plan.iterations == rounds
        errors[rounds] = np.max(np.abs(plan.inputs - reference.inputs) / case.u_range)
    assert errors[6] < 1e-4
    assert errors[1] > 10 * errors[6]  # the check resolves the linearization error


@pytest.mark.parametrize(("name", "offset", "tolerance"), [
    ("quadcopter", EASY_OFFSET["quadcopter"], 1e-4),
    ("boat", EASY_OFFSET["boat"], 1e-4),
    # The benchmark's start, 5 m up: the terminal set is out of reach, the slack is active.
    ("quadcopter", [4.67, 2.33, 5.0], 1e-3),
])
def test_ipopt_equals_ltv_mpc_cold_start(name: str, offset: list[float], tolerance: float,
                                         ipopt) -> None:
    """The MPC's cold-start SQP (Clarabel, exact cones) reaches IPOPT's first input."""
    case, model = CASES[name], CASES[name].model
    x0 = case.start(offset)
    reference = cold_solve(ipopt[name], x0)
    mpc = MPC(model, horizon=HORIZON, dt=DT, Q=case.Q, R=case.R, solver="clarabel",
              terminal="ellipsoid", terminal_weight=case.P, terminal_gain=case.K,
              alpha=case.alpha,
              options={"cold_start_tolerance": 1e-6, "gap_tolerance": 1e-6})
    np.testing.assert_array_equal(mpc.P_terminal, case.P)
    assert mpc.alpha_bar == case.alpha
    plan = mpc.solve(x0, THETA)
    assert not plan.fallback
    error = np.max(np.abs(plan.first_input - reference.first_input) / case.u_range)
    assert error < tolerance
    assert plan.terminal.slack == pytest.approx(reference.slack, abs=1e-4)


@pytest.mark.parametrize("kind", ["ipopt", "qpmpc"])
def test_warm_started_closed_loop(kind: str, ipopt, record_property) -> None:
    """20 warm-started steps from 5 m up: solved every step, constraints held, descending.

    Step times are recorded (``record_property``), never asserted.
    """
    case = CASES["quadcopter"]
    model = case.model
    controller = ipopt["quadcopter"] if kind == "ipopt" else QpmpcLTV(
        model, horizon=HORIZON, dt=DT, Q=case.Q, R=case.R, P=case.P)
    x0 = np.zeros(model.nx)
    x0[:3] = [4.0, 2.0, 5.0]
    run = closed_loop(controller, model, x0, THETA, steps=20, dt=DT)
    assert run.success.all()
    assert run.states.shape == (21, model.nx) and run.total_ms.shape == (20,)
    assert within(run.inputs, model.u_lower, model.u_upper, 1e-6)
    assert within(run.states, model.x_lower, model.x_upper, 1e-6)
    start_error = np.linalg.norm(x0[:3] - THETA)
    assert np.linalg.norm(run.states[-1, :3] - THETA) < 0.5 * start_error
    record_property(f"{kind}_median_solve_ms", float(np.median(run.solve_ms[1:])))
    record_property(f"{kind}_median_total_ms", float(np.median(run.total_ms[1:])))
    record_property(f"{kind}_median_iterations", float(np.median(run.iterations[1:])))
