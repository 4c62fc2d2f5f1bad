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


def _blank_run_log(kinds, steps, horizon_steps=4):
    """A :class:`sim.records.RunLog` of ``steps`` steps with every value zero (``False``,
    ``"solved"``), the dimensions taken from each kind's vehicle class; tests replace the
    fields they check (``dataclasses.replace``)."""
    from ltv_mpc.models.registry import vehicle_class
    from sim.records import STEP_FIELDS, TIMING_KEYS, RunLog

    K = steps
    flags = {"alpha_exceeds", "triggered", "updated", "stop_met", "fallback",
             "warm_start_reset", "hard_satisfied"}
    arrays = {"t": np.arange(K + 1) * 0.1, "kinds": np.array(list(kinds)),
              "negotiating": np.zeros(K, dtype=bool), "theta_disagreement": np.zeros(K),
              "msg_step": np.zeros(0, dtype=int), "msg_sender": np.zeros(0, dtype=int),
              "msg_t": np.zeros(0), "msg_theta": np.zeros((0, 3)),
              "wind_agent": np.zeros(0, dtype=int), "wind_start": np.zeros(0),
              "wind_stop": np.zeros(0), "wind_acceleration": np.zeros((0, 3))}
    for i, kind in enumerate(kinds):
        model = vehicle_class(kind)()
        shapes = {"x": (K + 1, model.nx), "u": (K, model.nu), "theta": (K, 3),
                  "y_hat_T": (K, 3), "disturbance": (K, model.nx)}
        for name in STEP_FIELDS:
            if name in flags:
                arrays[f"agent{i}_{name}"] = np.zeros(K, dtype=bool)
            elif name == "status":
                arrays[f"agent{i}_{name}"] = np.full(K, "solved")
            elif name == "iterations":
                arrays[f"agent{i}_{name}"] = np.zeros(K, dtype=int)
            else:
                arrays[f"agent{i}_{name}"] = np.zeros(shapes.get(name, (K,)))
        for phase in TIMING_KEYS:
            arrays[f"agent{i}_timing_{phase}"] = np.zeros(K)
        arrays[f"agent{i}_alpha_bar"] = np.array(1.0)
        arrays[f"agent{i}_pred0_outputs"] = np.zeros((horizon_steps + 1, 3))
    return RunLog.from_arrays(arrays)


@pytest.fixture(scope="session")
def blank_run_log():
    """:func:`_blank_run_log`: ``blank_run_log(kinds, steps) -> RunLog`` of zeros."""
    return _blank_run_log
