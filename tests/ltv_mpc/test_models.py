"""Models: analytic Jacobians, RK4 and its exact sensitivities, against independent references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ltv_mpc import Boat, ConfigError, DimensionError, Quadcopter
from ltv_mpc.discretize import linearize, rk4_step, rollout, sensitivity_pattern

MODELS = [Quadcopter(), Boat()]


def random_points(model, n, seed):
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(model.x_lower), model.x_lower, -5.0)
    hi = np.where(np.isfinite(model.x_upper), model.x_upper, 5.0)
    X = rng.uniform(0.95 * lo, 0.95 * hi, size=(n, model.nx))
    U = rng.uniform(model.u_lower, model.u_upper, size=(n, model.nu))
    return X, U


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.kind)
def test_jacobians_match_central_differences(model):
    X, U = random_points(model, 40, seed=1)
    A, B = model.jacobians(X, U)
    eps = 1e-6
    for j in range(model.nx):
        e = np.zeros(model.nx)
        e[j] = eps
        fd = (model.f(X + e, U) - model.f(X - e, U)) / (2 * eps)
        np.testing.assert_allclose(A[:, :, j], fd, atol=1e-6, rtol=1e-6)
    for j in range(model.nu):
        e = np.zeros(model.nu)
        e[j] = eps
        fd = (model.f(X, U + e) - model.f(X, U - e)) / (2 * eps)
        np.testing.assert_allclose(B[:, :, j], fd, atol=1e-6, rtol=1e-6)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.kind)
def test_rk4_sensitivities_match_central_differences(model):
    X, U = random_points(model, 12, seed=2)
    h = 0.1
    A, B, F = linearize(model, X, U, h)
    eps = 1e-6
    for k in range(X.shape[0]):
        np.testing.assert_allclose(F[k], rk4_step(model, X[k], U[k], h), atol=1e-14)
        for j in range(model.nx):
            e = np.zeros(model.nx)
            e[j] = eps
            fd = (rk4_step(model, X[k] + e, U[k], h) - rk4_step(model, X[k] - e, U[k], h))
            np.testing.assert_allclose(A[k, :, j], fd / (2 * eps), atol=1e-7)
        for j in range(model.nu):
            e = np.zeros(model.nu)
            e[j] = eps
            fd = (rk4_step(model, X[k], U[k] + e, h) - rk4_step(model, X[k], U[k] - e, h))
            np.testing.assert_allclose(B[k, :, j], fd / (2 * eps), atol=1e-7)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.kind)
def test_structural_pattern_covers_every_nonzero(model):
    mask_A, mask_B = sensitivity_pattern(model)
    X, U = random_points(model, 50, seed=3)
    A, B, _ = linearize(model, X, U, 0.1)
    assert np.all(A[:, ~mask_A] == 0.0)
    assert np.all(B[:, ~mask_B] == 0.0)
    assert mask_A.sum() < model.nx**2  # the pattern is really sparser than dense


@pytest.mark.parametrize("model", MODELS, ids=lambda m: m.kind)
def test_rk4_step_matches_solve_ivp(model):
    X, U = random_points(model, 5, seed=4)
    h = 0.1
    for x, u in zip(X, U, strict=True):
        ref = solve_ivp(lambda _t, s, u=u: model.f(s, u), (0.0, h), x, rtol=1e-12,
                        atol=1e-12).y[:, -1]
        # RK4 has local error O(h^5): with h = 0.1 it is well below 1e-4 here.
        np.testing.assert_allclose(rk4_step(model, x, u, h), ref, atol=1e-4)
        # and it converges at fourth order: halving h twice cuts the error ~16x per halving
        fine = rollout(model, x, np.tile(u, (4, 1)), h / 4)[-1]
        assert np.max(np.abs(fine - ref)) < np.max(np.abs(rk4_step(model, x, u, h) - ref)) / 50
        assert np.max(np.abs(fine - ref)) < 1e-6


def test_quadcopter_hover_is_equilibrium_and_maps():
    q = Quadcopter()
    theta = np.array([1.0, -2.0, 3.0])
    x_bar, u_bar = q.steady_state(theta)
    np.testing.assert_allclose(q.f(x_bar, u_bar), 0.0, atol=1e-15)
    np.testing.assert_allclose(q.output(x_bar), theta)
    b = Boat()
    xb, ub = b.steady_state(theta)
    np.testing.assert_allclose(b.f(xb, ub), 0.0, atol=1e-15)
    np.testing.assert_allclose(b.output(xb), [1.0, -2.0, 0.0])


def test_quadcopter_tilt_gives_horizontal_acceleration():
    q = Quadcopter()
    x = np.zeros(9)
    x[7] = 0.3  # pitch forward, yaw 0: accelerate along +x by g tan(theta)
    xdot = q.f(x, np.zeros(4))
    assert xdot[3] == pytest.approx(9.81 * np.tan(0.3))
    assert xdot[4] == pytest.approx(0.0, abs=1e-15)
    x[8] = np.pi / 2  # the same pitch with yaw 90 deg accelerates along +y
    assert q.f(x, np.zeros(4))[4] == pytest.approx(9.81 * np.tan(0.3))


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"tau_phi": 0.0}, "tau_phi"), ({"dx": -1.0}, "dx"), ({"tilt_max": 2.0}, "tilt_max"),
    ({"g": float("nan")}, "g"),
])
def test_bad_parameters_name_the_field(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        Quadcopter(**kwargs)


def test_shape_errors_state_actual_and_expected():
    with pytest.raises(DimensionError, match=r"expected \(\.\.\., 9\)"):
        Quadcopter().f(np.zeros(8), np.zeros(4))
