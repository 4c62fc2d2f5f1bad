"""Shared fixtures: the paper's weights and terminal ingredients built without alpha search."""

from __future__ import annotations

import numpy as np
import pytest

from ltv_mpc import Boat, Quadcopter
from terminal_sets import kappa_bound, lqr_gain, lyapunov_weight, steady_state_linearization

Q_QUAD = np.diag([30.0, 30, 6, 1, 1, 1, 1, 1, 1])
R_QUAD = np.eye(4)
Q_BOAT = np.diag([5.0, 5, 1, 1, 1, 1])
R_BOAT = np.eye(3)


def fast_ingredients(model, Q, R, alpha):
    """K, P (kappa = 0.9 of its bound) and a given alpha: no alpha_bar search in unit tests."""
    A, B = steady_state_linearization(model)
    K = lqr_gain(model, Q, R)
    P = lyapunov_weight(A, B, K, Q, R, 0.9 * kappa_bound(A, B, K))
    return {"terminal_weight": P, "terminal_gain": K, "alpha": alpha}


@pytest.fixture(scope="session")
def quad_setup():
    model = Quadcopter()
    return model, Q_QUAD, R_QUAD, fast_ingredients(model, Q_QUAD, R_QUAD, 0.196)


@pytest.fixture(scope="session")
def boat_setup():
    model = Boat()
    return model, Q_BOAT, R_BOAT, fast_ingredients(model, Q_BOAT, R_BOAT, 1.2111)
