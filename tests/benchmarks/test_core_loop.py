"""The core-loop benchmark's logic on a tiny run (no timing thresholds)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.core_loop import _lockstep, run_interleaved
from ltv_mpc import Boat, Quadcopter


def test_interleaved_repeats_are_identical_runs_and_statistics_are_consistent():
    records = run_interleaved([Quadcopter(), Boat()], ["osqp", "clarabel"], steps=6, repeats=2)
    assert [(r["backend"], r["agent"]) for r in records] == [
        ("osqp", "quadcopter"), ("osqp", "boat"), ("clarabel", "quadcopter"),
        ("clarabel", "boat")]
    for r in records:
        # every repeat starts from a new controller: the same iterations at every step
        assert r["deterministic"] and "min_of_repeats" in r, r
        assert r["fallbacks"] == 0
        for phase in ("linearize", "assemble", "solve", "step"):
            assert 0.0 < r[phase]["median"] <= r[phase]["p99"], (phase, r[phase])
            # the per-step minimum over the repeats cannot exceed the pooled p99
            assert r["min_of_repeats"][phase]["median"] <= r[phase]["p99"]
        # the step is the sum of its phases, so its median is at least the largest phase's
        assert r["step"]["median"] >= r["solve"]["median"]
        in_solver = r["in_solver"]["median"]
        if r["backend"] == "osqp":  # OSQP's own timer counts a part of the solve phase
            assert 0.0 < in_solver <= r["solve"]["p99"]
        else:
            assert np.isnan(in_solver)


def test_generic_label_sets_the_tuned_keys_back_to_the_backend_defaults():
    from benchmarks.core_loop import backend_settings
    from ltv_mpc import ConfigError
    from ltv_mpc.solvers.osqp_ import DEFAULT_SETTINGS

    assert backend_settings("osqp", Boat) == ("osqp", {})
    solver, generic = backend_settings("osqp@generic", Boat)
    assert solver == "osqp" and set(generic) == set(Boat.solver_settings["osqp"])
    assert all(generic[k] == DEFAULT_SETTINGS[k] for k in generic)
    assert backend_settings("osqp@generic", Quadcopter) == ("osqp", {})
    # the two labels run different solver settings on the same closed loop: other iterations
    (tuned, *_), = _lockstep([Boat()], "osqp", 40)
    (generic_rows, *_), = _lockstep([Boat()], "osqp@generic", 40)
    assert not np.array_equal(tuned[:, 5], generic_rows[:, 5])
    records = run_interleaved([Boat()], ["osqp", "osqp@generic"], steps=6)
    assert [r["backend"] for r in records] == ["osqp", "osqp@generic"]
    with pytest.raises(ConfigError, match="backends"):
        backend_settings("osqp@fast", Boat)


def test_lockstep_leaves_each_agents_loop_unchanged():
    """Each agent's loop is the same whether it runs alone or in lockstep with another (whose
    turn comes first on alternate steps): the controllers share nothing."""
    (quad_alone, *_), = _lockstep([Quadcopter()], "osqp", 8)
    (boat_alone, *_), = _lockstep([Boat()], "osqp", 8)
    (quad, *_), (boat, *_) = _lockstep([Quadcopter(), Boat()], "osqp", 8)
    np.testing.assert_array_equal(quad[:, 5], quad_alone[:, 5])
    np.testing.assert_array_equal(boat[:, 5], boat_alone[:, 5])
