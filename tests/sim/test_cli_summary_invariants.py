"""summary.json is self-consistent on every built-in scenario, landed or cut short, with and
without message loss."""

import dataclasses

import pytest

from sim.runner import run_scenario
from sim.scenario import builtin, builtin_names


def _variants(name):
    s = builtin(name)
    lossy = dataclasses.replace(s.network, loss=0.5, seed=1)
    return {"full": s, "cut short": s.replace(duration=2.0),
            "lossy": s.replace(network=lossy)}


def _check(summary, log):
    steps = summary["steps"]
    assert steps == log.steps > 0
    assert summary["complete"] is True and summary["incomplete_reason"] is None
    assert summary["theta_disagreement_final"] <= summary["theta_disagreement_max"]
    assert (summary["rendezvous_time"] is None) == (not summary["rendezvous"])
    assert (summary["touchdown_time"] is None) == (not summary["touchdown"])
    assert (summary["landing_offset_xy"] is None) == (not summary["touchdown"])
    assert (summary["failure_reason"] is None) == summary["landed"]
    if summary["rendezvous"]:
        assert 0.0 <= summary["rendezvous_time"] < steps * summary["dt"] + 1e-9
    for agent, trace in zip(summary["agents"], log.agents, strict=True):
        assert isinstance(agent["deadline_misses"], int)
        assert 0 <= agent["deadline_misses"] <= steps - 1
        # the summary's per-agent counts are those of the recorded steps
        assert agent["theta_updates"] == int(trace.updated.sum())
        assert agent["fallback_steps"] == int(trace.fallback.sum())
        assert agent["alpha_max"] == float(trace.alpha.max())
    assert summary["theta_updates"] == len(log.messages)


@pytest.mark.parametrize("name", builtin_names())
def test_summary_invariants_on_every_builtin(name):
    seen = {}
    for variant, scenario in _variants(name).items():
        result = run_scenario(scenario)
        _check(result.summary, result.log)
        seen[variant] = result.summary
    # both sides of each invariant are exercised
    assert seen["full"]["landed"] and not seen["cut short"]["rendezvous"]
    assert seen["full"]["theta_disagreement_final"] == 0.0  # the quadcopter's theta follows
    lossy = seen["lossy"]                                     # the platform after rendezvous
    assert lossy["theta_disagreement_max"] > 0.0 or lossy["messages_updates"] == 0
