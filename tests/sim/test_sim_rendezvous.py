"""Algorithm 1's pure rules: eq. 11, projection, eq. 13, Lemma 2, stopping, platform."""

import numpy as np
import pytest

from ltv_mpc import ConfigError
from sim.rendezvous import (
    ThetaSet,
    initial_theta,
    next_alpha,
    on_platform,
    rendezvous_value,
    stopping_met,
    update_theta,
)

PLANE = ThetaSet()


def test_initial_theta_reproduces_paper():
    theta = initial_theta([[4, 2, 5], [-3, -1.5, 0]], [2 / 3, 4 / 3], PLANE)
    np.testing.assert_allclose(theta, [-2 / 3, -1 / 3, 0.0], atol=1e-12)
    np.testing.assert_allclose(np.round(theta, 2), [-0.67, -0.33, 0.0])


def test_initial_theta_before_projection_has_height():
    # the weighted mean itself is 5/3 m up; the projection puts it on the platform plane
    raw = initial_theta([[4, 2, 5], [-3, -1.5, 0]], [2 / 3, 4 / 3], ThetaSet(platform_height=1.0))
    assert raw[2] == 1.0


@pytest.mark.parametrize("weights", [[1.0, 1.5], [-1.0, 3.0]])
def test_initial_theta_rejects_bad_weights(weights):
    with pytest.raises(ConfigError, match="weight"):
        initial_theta([[0, 0, 0], [1, 1, 0]], weights, PLANE)


def test_projection_onto_plane_and_box():
    box = ThetaSet(platform_height=0.5, box=(-1.0, 1.0, -2.0, 2.0))
    np.testing.assert_allclose(box.project([3.0, -5.0, 7.0]), [1.0, -2.0, 0.5])
    np.testing.assert_allclose(box.project([0.2, 0.3, 0.0]), [0.2, 0.3, 0.5])


def test_update_moves_theta_by_exactly_eta_within_theta():
    theta = np.array([-2 / 3, -1 / 3, 0.0])
    y_hat = np.array([1.0, 2.0, 4.0])  # far, and above the plane
    upd = update_theta(theta, y_hat, eta=0.1, epsilon=0.1, theta_set=PLANE)
    assert upd.triggered and upd.updated
    step = upd.theta - theta
    assert step[2] == 0.0
    assert np.linalg.norm(step) == pytest.approx(0.1, abs=1e-12)
    # towards y_hat's xy (against the gradient of V_o)
    d = (y_hat - theta)[:2]
    np.testing.assert_allclose(step[:2], 0.1 * d / np.linalg.norm(d), atol=1e-12)


def test_no_update_when_rendezvous_condition_holds():
    theta = np.array([0.0, 0.0, 0.0])
    y_hat = np.array([0.2, 0.2, 0.1])  # V_o = 0.09 <= 0.1
    assert rendezvous_value(y_hat, theta) == pytest.approx(0.09)
    upd = update_theta(theta, y_hat, eta=0.1, epsilon=0.1, theta_set=PLANE)
    assert not upd.triggered and not upd.updated
    np.testing.assert_array_equal(upd.theta, theta)


def test_update_skipped_when_gradient_within_theta_vanishes():
    theta = np.array([1.0, 2.0, 0.0])
    upd = update_theta(theta, [1.0, 2.0, 3.0], eta=0.1, epsilon=0.1, theta_set=PLANE)
    assert upd.triggered and not upd.updated
    np.testing.assert_array_equal(upd.theta, theta)


def test_lemma2_alpha_policies():
    H = np.eye(3)
    P = np.diag([4.0, 1.0, 1.0])
    d = np.array([0.1, 0.0, 0.0])  # ||d||_P = 0.2
    assert next_alpha("lemma2", 0.5, 0.6, H, P, d) == pytest.approx(0.7)
    assert next_alpha("capped", 0.5, 0.6, H, P, d) == pytest.approx(0.6)
    assert next_alpha("fixed", 0.3, 0.6, H, P, d) == pytest.approx(0.6)
    with pytest.raises(ConfigError, match="alpha_policy"):
        next_alpha("wild", 0.5, 0.6, H, P, d)


def test_stopping_and_platform():
    assert stopping_met([0.05, 0.0, 0.05], [0, 0, 0], 0.1)
    assert not stopping_met([0.1, 0.1, 0.0], [0, 0, 0], 0.1)
    assert on_platform([0.45, 0.45], [0.0, 0.0], 0.0, 1.0)
    assert not on_platform([0.6, 0.0], [0.0, 0.0], 0.0, 1.0)
    # rotated by 45 degrees: the corner direction reaches 0.707 m
    assert on_platform([0.65, 0.0], [0.0, 0.0], np.pi / 4, 1.0)
