"""K, P and kappa: the Riccati and Lyapunov equations, and the input validation."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from ltv_mpc.errors import ConfigError, DimensionError
from ltv_mpc.models import Boat, Quadcopter
from terminal_sets import compute_terminal_ingredients, kappa_bound, steady_state_linearization


def test_K_is_the_lqr_solution(agent):
    A, B = steady_state_linearization(agent.model)
    X = scipy.linalg.solve_continuous_are(A, B, agent.Q, agent.R)
    residual = A.T @ X + X @ A - X @ B @ np.linalg.solve(agent.R, B.T @ X) + agent.Q
    assert np.max(np.abs(residual)) <= 1e-9 * np.max(np.abs(X))
    K_are = -np.linalg.solve(agent.R, B.T @ X)
    np.testing.assert_allclose(agent.ingredients.K, K_are, atol=1e-8)


def test_closed_loop_is_hurwitz_and_kappa_in_bound(agent):
    ing = agent.ingredients
    A, B = steady_state_linearization(agent.model)
    eigs = np.linalg.eigvals(A + B @ ing.K)
    assert np.max(eigs.real) < 0
    assert ing.kappa_bound == pytest.approx(-np.max(eigs.real), rel=1e-12)
    assert 0 <= ing.kappa < ing.kappa_bound
    assert ing.kappa == pytest.approx(0.9 * ing.kappa_bound, rel=1e-12)


def test_P_solves_the_lyapunov_equation(agent):
    ing = agent.ingredients
    A, B = steady_state_linearization(agent.model)
    A_shift = A + B @ ing.K + ing.kappa * np.eye(agent.model.nx)
    Q_star = agent.Q + ing.K.T @ agent.R @ ing.K
    residual = A_shift.T @ ing.P + ing.P @ A_shift + Q_star
    assert np.max(np.abs(residual)) <= 1e-9
    np.testing.assert_array_equal(ing.P, ing.P.T)
    assert np.min(np.linalg.eigvalsh(ing.P)) > 0


def test_explicit_kappa_is_used():
    model = Boat()
    Q, R = np.diag([5.0, 5.0, 1, 1, 1, 1]), np.eye(3)
    ing = compute_terminal_ingredients(model, Q, R, kappa=0.5)
    assert ing.kappa == 0.5
    A, B = steady_state_linearization(model)
    assert ing.kappa_bound == pytest.approx(kappa_bound(A, B, ing.K))


Q_QUAD = np.diag([30.0, 30, 6, 1, 1, 1, 1, 1, 1])
ASYMMETRIC = Q_QUAD.copy()
ASYMMETRIC[0, 1] = 1.0
INDEFINITE = Q_QUAD.copy()
INDEFINITE[2, 2] = -1.0
WITH_NAN = np.eye(4)
WITH_NAN[0, 0] = np.nan


@pytest.mark.parametrize(("changes", "error", "words"), [
    ({"Q": np.eye(3)}, DimensionError, ["Q", "(3, 3)", "(9, 9)"]),
    ({"R": np.eye(9)}, DimensionError, ["R", "(4, 4)"]),
    ({"Q": ASYMMETRIC}, ConfigError, ["Q", "symmetric"]),
    ({"Q": INDEFINITE}, ConfigError, ["Q", "-1", "positive-definite"]),
    ({"R": WITH_NAN}, ConfigError, ["R", "finite"]),
    ({"kappa": -0.1}, ConfigError, ["kappa", "-0.1", "[0, 1)"]),
    ({"kappa": 1.5}, ConfigError, ["kappa", "1.5", "[0, 1)"]),
    ({"kappa_fraction": 1.0}, ConfigError, ["kappa_fraction", "1.0", "[0, 1)"]),
    ({"variant": "double"}, ConfigError, ["variant", "'double'", "'full'", "'half'"]),
    ({"n_starts": 0}, ConfigError, ["n_starts", "0", ">= 1"]),
    ({"seed": -1}, ConfigError, ["seed", "-1", "non-negative"]),
])
def test_bad_input_names_field_value_and_expectation(changes, error, words):
    args = {"Q": Q_QUAD, "R": np.eye(4)} | changes
    Q, R = args.pop("Q"), args.pop("R")
    with pytest.raises(error) as info:
        compute_terminal_ingredients(Quadcopter(), Q, R, use_cache=False, **args)
    for word in words:
        assert word in str(info.value)


def test_pbh_finds_the_unreachable_unstable_mode_and_only_that():
    from terminal_sets import pbh_stabilizable, zero_order_hold

    double_integrator = (np.array([[0.0, 1.0], [0.0, 0.0]]), np.array([[0.0], [1.0]]))
    assert pbh_stabilizable(*double_integrator, discrete=False) == (True, None)
    assert pbh_stabilizable(*zero_order_hold(*double_integrator, 0.1), discrete=True)[0]
    # an uncontrolled integrator beside a controlled one: not stabilizable, at eigenvalue 0
    A, B = np.zeros((2, 2)), np.array([[1.0], [0.0]])
    ok, lam = pbh_stabilizable(A, B, discrete=False)
    assert not ok and lam == 0
    # an uncontrolled but stable mode does not need the input
    A = np.diag([0.0, -1.0])
    assert pbh_stabilizable(A, B, discrete=False)[0]
    assert pbh_stabilizable(*zero_order_hold(A, B, 0.1), discrete=True)[0]
