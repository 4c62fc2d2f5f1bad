"""The core-loop benchmark's logic on a tiny run (no timing thresholds)."""

from __future__ import annotations

import numpy as np

from benchmarks.core_loop import run_interleaved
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
