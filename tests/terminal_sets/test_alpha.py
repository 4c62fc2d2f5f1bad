"""r1 and alpha_bar: closed forms against brute force, tightness, and the simulation check."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
import scipy.optimize

from ltv_mpc.models import Model
from terminal_sets import (
    compute_terminal_ingredients,
    constraint_radii,
    max_decrease,
    simulate_terminal_set,
    whitening,
)
from terminal_sets.alpha import decrease_problem, r1_radius

Constraint = tuple[Callable[[np.ndarray], np.ndarray], float]


def constraint_functions(model: Model, K: np.ndarray) -> dict[str, Constraint]:
    """Value (batched over rows of d) and bound of every constraint, at theta = 0."""
    out: dict[str, Constraint] = {}
    for i, name in enumerate(model.state_names):
        if np.isfinite(model.x_upper[i]):
            out[f"|{name}|"] = (lambda d, i=i: np.abs(d[:, i]), float(model.x_upper[i]))
    for j, name in enumerate(model.input_names):
        out[name] = (lambda d, j=j: np.abs(d @ K[j]), float(model.u_upper[j]))
    for cons in model.norm_constraints:
        idx = list(cons.indices)
        out[cons.name] = (lambda d, idx=idx: np.linalg.norm(d[:, idx], axis=1), cons.bound)
    return out


def sphere_points(P: np.ndarray, radius: float, n: int, seed: int) -> np.ndarray:
    z = np.random.default_rng(seed).standard_normal((n, P.shape[0]))
    z *= radius / np.linalg.norm(z, axis=1, keepdims=True)
    return np.linalg.solve(whitening(P), z.T).T


def brute_force_max(value: Callable[[np.ndarray], np.ndarray], P: np.ndarray,
                    radius: float) -> tuple[float, float]:
    """(max over 20000 boundary samples, max after local ascent from the 5 best)."""
    D = sphere_points(P, radius, 20_000, seed=3)
    vals = value(D)
    W = whitening(P)
    best = float(np.max(vals))
    for k in np.argsort(vals)[-5:]:
        res = scipy.optimize.minimize(
            lambda z: -value(np.linalg.solve(W, z)[None, :])[0], W @ D[k], method="SLSQP",
            constraints=[{"type": "eq", "fun": lambda z: z @ z - radius**2}],
            options={"ftol": 1e-14, "maxiter": 500})
        best = max(best, -float(res.fun))
    return float(np.max(vals)), best


def test_r1_closed_form_matches_brute_force(agent):
    ing, model = agent.ingredients, agent.model
    functions = constraint_functions(model, ing.K)
    radii = constraint_radii(model, ing.K, ing.P)
    assert {entry.name for entry in radii} == set(functions)
    for entry in radii:
        value, bound = functions[entry.name]
        sampled, refined = brute_force_max(value, ing.P, entry.radius)
        assert sampled <= bound * (1 + 1e-12), entry.name
        assert refined == pytest.approx(bound, rel=1e-6), entry.name
    assert ing.r1 == min(entry.radius for entry in radii)
    assert ing.r1 == r1_radius(radii).radius


def test_paper_weights_bind_on_a_constraint(agent):
    ing = agent.ingredients
    assert ing.alpha_bar == ing.r1
    assert ing.binding_constraint == r1_radius(constraint_radii(agent.model, ing.K, ing.P)).name
    assert ing.margins["decrease_max"] < 0


def test_alpha_bar_passes_the_simulation_check(agent):
    report = simulate_terminal_set(agent.model, agent.ingredients, n_points=2000, duration=3.0)
    assert report.n_points == 2000
    assert report.n_violations == 0, report.violations
    assert min(report.worst_margins.values()) >= 0.0


def test_twenty_percent_larger_violates_the_binding_constraint(agent):
    ing = agent.ingredients
    value, bound = constraint_functions(agent.model, ing.K)[ing.binding_constraint]
    D = sphere_points(ing.P, 1.2 * ing.r1, 20_000, seed=5)
    assert np.max(value(D)) > bound


def test_decrease_binding_case_is_tight(decrease_bound_agent):
    agent = decrease_bound_agent
    ing = agent.ingredients
    assert ing.binding_constraint == "decrease"
    assert ing.alpha_bar < ing.r1
    assert -1e-3 < ing.margins["decrease_max"] <= 0.0
    problem = decrease_problem(agent.model, ing.K, ing.P, agent.Q, agent.R, ing.kappa, "full")
    assert max_decrease(problem, 1.2 * ing.alpha_bar).value > 0.0
    report = simulate_terminal_set(agent.model, ing, n_points=2000, duration=3.0)
    assert report.n_violations == 0, report.violations


def test_half_variant_is_weaker_than_full(decrease_bound_agent):
    agent = decrease_bound_agent
    half = compute_terminal_ingredients(agent.model, agent.Q, agent.R, kappa_fraction=0.3,
                                        variant="half")
    assert half.alpha_bar > agent.ingredients.alpha_bar
    report = simulate_terminal_set(agent.model, half, n_points=500, variant="half")
    assert report.n_violations == 0, report.violations


def test_result_is_deterministic(agent):
    again = compute_terminal_ingredients(agent.model, agent.Q, agent.R, use_cache=False)
    assert again.alpha_bar == agent.ingredients.alpha_bar
    np.testing.assert_array_equal(again.P, agent.ingredients.P)
