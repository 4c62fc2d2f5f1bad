"""The guard benchmark's cases are the scenarios its docs name."""

from __future__ import annotations

from benchmarks.guard_cases import cases
from sim.scenario import builtin


def test_the_far_starts_move_only_the_positions_and_the_last_runs_parallel_on_clarabel():
    c = cases()
    assert list(c) == ["wind-boat", "far start", "far start, parallel, clarabel"]
    assert c["wind-boat"] == builtin("wind-boat")
    guarded, far, parallel = builtin("nominal-guarded"), c["far start"], c[
        "far start, parallel, clarabel"]
    assert [a.position for a in far.agents] == [(12.0, -8.0, 6.0), (-6.0, 5.0, 0.0)]
    assert far.landing == guarded.landing and far.mode == guarded.mode
    assert [a.kind for a in far.agents] == [a.kind for a in guarded.agents]
    assert (parallel.mode, parallel.solver) == ("parallel", "clarabel")
    assert parallel.agents == far.agents
