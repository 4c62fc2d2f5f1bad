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


def test_a_vehicle_wind_does_not_disturb_gets_its_own_gust():
    from benchmarks.osqp_settings import OWN_GUST, scenarios

    assert [name for name, _ in scenarios("quadcopter")] == ["wind"]
    (_, wind), (name, own) = scenarios("boat")
    boat = [a.kind for a in own.agents].index("boat")
    assert name == "wind-boat" and own.name == "wind-boat"
    assert [w.agent for w in own.winds] == [boat] * len(wind.winds)
    assert all(w.acceleration == OWN_GUST["boat"] for w in own.winds)
    assert [(w.start, w.stop) for w in own.winds] == [(w.start, w.stop) for w in wind.winds]


def test_loops_are_those_of_the_chosen_vehicle():
    for agent in ("quadcopter", "boat"):
        for name, model, x0, _, steps, (Q, R) in loops(agent):
            assert model.kind == agent and x0.shape == (model.nx,)
            assert np.shape(Q) == (model.nx,) and np.shape(R) == (model.nu,)
            assert steps in (40, 200), name


def test_main_applies_candidates_to_the_chosen_agent_and_gives_min_of_rounds(
        monkeypatch, capsys):
    """``--agent boat``: the loops are the boat's, the scenario is asked for the boat with the
    candidate's settings, and with two rounds of the same run each loop gets its per-step
    minimum."""
    import benchmarks.osqp_settings as tool

    real_loops = tool.loops
    seen_loops, seen_wind = [], []

    def short_loops(agent="quadcopter"):
        seen_loops.append(agent)
        return [(name, m, x0, th, 5, w) for name, m, x0, th, _, w in real_loops(agent)]

    def fake_wind(settings, agent, scenario):
        seen_wind.append((agent, scenario.name, settings))
        return {"median_ms": 1.0, "p99_ms": 2.0, "max_ms": 3.0, "iterations_median": 1.0,
                "iterations_max": 2, "iterations_total": 3, "theta_updates": 4,
                "landed": True, "offset_m": 0.005}

    monkeypatch.setattr(tool, "loops", short_loops)
    monkeypatch.setattr(tool, "_wind", fake_wind)
    assert tool.main(["--agent", "boat", "--repeats", "2", "{}", '{"scaling": 1}']) == 0
    out = capsys.readouterr().out
    assert seen_loops == ["boat", "boat"]
    assert seen_wind == [("boat", name, c) for name in ("wind", "wind-boat")
                         for c in ({}, {"scaling": 1})] * 2
    assert '"scaling": 0' in out.splitlines()[0]  # the header names the boat's tuned defaults
    mins = [line for line in out.splitlines() if line.startswith("min of 2 rounds")]
    assert len(mins) == 4 and all("median" in line for line in mins), out
