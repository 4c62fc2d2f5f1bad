"""Inner polytope inside the ellipsoid, its volume by Monte Carlo, and Lemma 2's growth."""

from __future__ import annotations

import numpy as np
import pytest

from terminal_sets import (
    check_inner_polytope,
    inner_polytope,
    inner_polytope_vertices,
    inscribed_box_volume_ratio,
    lemma2_alpha,
    p_norm,
    whitening,
)


def random_spd(n: int, seed: int) -> np.ndarray:
    M = np.random.default_rng(seed).standard_normal((n, n))
    return M @ M.T + 0.1 * np.eye(n)


@pytest.mark.parametrize("facets", [8])
def test_paper_polytope_lies_in_ellipsoid_and_volume_matches(agent, facets):
    P = agent.ingredients.P
    nx = P.shape[0]
    poly = inner_polytope(P, facets)
    rep = check_inner_polytope(P, poly, facets, n_directions=200, n_samples=200_000)
    assert rep.n_vertices == facets ** (nx // 2) * 2 ** (nx % 2)
    assert rep.max_facet_residual <= 1e-12
    assert rep.min_active_facets >= nx
    assert rep.max_vertex_p_norm <= 1.0 + 1e-12
    assert rep.max_support_ratio <= 1.0 + 1e-12
    assert rep.max_vertex_lp_gap <= 1e-9
    assert abs(rep.volume_ratio_monte_carlo - rep.volume_ratio) <= 4.0 * rep.monte_carlo_stderr
    assert rep.volume_ratio > inscribed_box_volume_ratio(nx)


@pytest.mark.parametrize(("nx", "facets"), [(4, 4), (5, 6), (6, 12)])
def test_random_ellipsoid_polytope(nx, facets):
    P = random_spd(nx, seed=nx)
    poly = inner_polytope(P, facets)
    rep = check_inner_polytope(P, poly, facets, n_directions=100, n_samples=100_000, seed=nx)
    assert rep.max_vertex_p_norm <= 1.0 + 1e-12
    assert rep.max_support_ratio <= 1.0 + 1e-12
    assert rep.max_vertex_lp_gap <= 1e-9
    assert abs(rep.volume_ratio_monte_carlo - rep.volume_ratio) <= 4.0 * rep.monte_carlo_stderr
    assert rep.volume_ratio > inscribed_box_volume_ratio(nx)


def test_vertices_scale_with_alpha():
    P = random_spd(6, seed=1)
    poly = inner_polytope(P, 8)
    alpha = 0.37
    V = alpha * inner_polytope_vertices(P, 8)
    assert np.all(alpha * poly.h + 1e-12 >= V @ poly.H.T)
    assert np.max(p_norm(V, P)) <= alpha * (1 + 1e-12)


def test_inscribed_box_bound_in_two_dimensions():
    # the largest square in the unit disk has side sqrt(2): area 2 of pi
    assert inscribed_box_volume_ratio(2) == pytest.approx(2.0 / np.pi)


def test_lemma2_growth_is_exact():
    P = random_spd(9, seed=2)
    H_x = np.zeros((9, 3))
    H_x[:3, :3] = np.eye(3)
    delta = np.array([0.1, -0.05, 0.02])
    grown = lemma2_alpha(0.2, H_x, P, delta)
    assert grown - 0.2 == pytest.approx(np.sqrt(delta @ P[:3, :3] @ delta), rel=1e-14)
    assert lemma2_alpha(0.2, H_x, np.eye(9), delta) == pytest.approx(0.2 + np.linalg.norm(delta))
    assert lemma2_alpha(0.2, H_x, P, np.zeros(3)) == 0.2


def test_lemma2_shifted_set_contains_the_old_one(agent):
    ing, model = agent.ingredients, agent.model
    delta = np.array([0.1, 0.0, 0.0])
    grown = lemma2_alpha(ing.alpha_bar, model.H_x, ing.P, delta)
    z = np.random.default_rng(0).standard_normal((5000, model.nx))
    z *= ing.alpha_bar / np.linalg.norm(z, axis=1, keepdims=True)
    X = np.linalg.solve(whitening(ing.P), z.T).T  # on the old boundary, centre x_bar(0) = 0
    x_bar_new = model.H_x @ delta
    assert np.max(p_norm(X - x_bar_new, ing.P)) <= grown * (1 + 1e-12)


def test_lemma2_growth_of_a_tenth_metre_step_exceeds_alpha_bar(agent):
    ing, model = agent.ingredients, agent.model
    for axis in range(2):
        step = lemma2_alpha(0.0, model.H_x, ing.P, 0.1 * np.eye(3)[axis])
        assert step == pytest.approx(0.1 * np.sqrt(ing.P[axis, axis]), rel=1e-12)
    if model.kind == "quadcopter":
        assert 0.44 < step < 0.46
        assert step > 2 * ing.alpha_bar
