"""The OSQP-settings tuning tool: candidates in lockstep are independent, and apply per vehicle."""

from __future__ import annotations

import numpy as np

from benchmarks.osqp_settings import _lockstep, loops
from ltv_mpc import MPC


def _controllers(model, Q, R, candidates):
    return [MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="osqp", solver_settings=c)
            for c in candidates]


def test_lockstep_candidates_do_not_share_state():
    """Two controllers with the same settings advanced in lockstep make the same run as one
    alone, step for step; another setting changes the iterations, not the closed loop."""
    (_, model, x0, theta, _, (Q, R)), _ = loops("boat")
    alone = _lockstep(_controllers(model, Q, R, [{}]), x0, theta, 8)[0]
    same, also, generic = _lockstep(
        _controllers(model, Q, R, [{}, {}, {"scaling": 1, "check_termination": 2}]),
        x0, theta, 8)
    for r in (same, also):
        np.testing.assert_array_equal(r["iterations"], alone["iterations"])
        assert r["cost"] == alone["cost"] and r["final_error_m"] == alone["final_error_m"]
    assert generic["iterations_total"] != alone["iterations_total"]
    assert abs(generic["cost"] - alone["cost"]) <= 1e-3 * alone["cost"]
    assert alone["times"].shape == (7,)  # the cold start is left out


def test_loops_are_those_of_the_chosen_vehicle():
    for agent in ("quadcopter", "boat"):
        for name, model, x0, _, steps, (Q, R) in loops(agent):
            assert model.kind == agent and x0.shape == (model.nx,)
            assert np.shape(Q) == (model.nx,) and np.shape(R) == (model.nu,)
            assert steps in (40, 200), name
