"""Closed-loop runs of the built-in scenarios: rendezvous, landing, messages, feasibility."""

import numpy as np
import pytest

from sim.analysis import drift, max_theta_excursion
from sim.results import load_run
from sim.runner import run_scenario
from sim.scenario import builtin

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs")
    result = {name: run_scenario(builtin(name), out_dir=out / name)
              for name in ("nominal", "wind", "wind-no-terminal")}
    result["wind-capped"] = run_scenario(builtin("wind").replace(alpha_policy="capped"))
    return result


@pytest.mark.parametrize("name", ["nominal", "wind", "wind-no-terminal"])
def test_rendezvous_and_landing(runs, name):
    s = runs[name].summary
    assert s["rendezvous"] and s["landed"]
    assert s["touchdown_time"] >= s["rendezvous_time"]
    assert s["landing_offset_xy"] < 0.1
    assert s["max_constraint_violation"] < 1e-2
    np.testing.assert_allclose(s["theta_initial"], [-2 / 3, -1 / 3, 0.0], atol=1e-9)
    # the boat holds the rendezvous point, the quadcopter sits on its platform
    quad, boat = (np.array(a["final_output"]) for a in s["agents"])
    assert np.linalg.norm(boat[:2] - np.array(s["theta_final"])[:2]) < 0.1
    assert abs(quad[2]) <= 0.05


def test_nominal_uses_far_fewer_messages_than_periodic(runs):
    s = runs["nominal"].summary
    assert s["messages_sent"] <= 4
    assert s["messages_periodic"] >= 10 * max(s["messages_sent"], 1)
    assert s["theta_updates"] == s["messages_sent"]


def test_wind_drifts_the_quadcopter_and_renegotiates_theta(runs):
    nominal = runs["nominal"].log
    for name in ("wind", "wind-no-terminal"):
        r = runs[name]
        assert drift(r.log, nominal) > 3.0
        assert r.summary["theta_updates"] >= 5
        assert r.summary["messages_sent"] < r.summary["messages_periodic"] / 3


def test_wind_with_terminal_constraints_solves_every_step(runs):
    s = runs["wind"].summary
    assert s["feasible_all_steps"] and s["fallback_steps"] == 0
    quad, boat = runs["wind"].log.agents
    assert set(np.unique(quad.status)) <= {"solved", "solved_inaccurate"}
    # the terminal-constraint status is recorded per step; the hard constraint holds on most
    hard = quad.hard_satisfied
    assert hard.shape == quad.alpha.shape
    assert hard.mean() > 0.8
    assert s["terminal_violated_steps"] == int(np.sum(~hard) + np.sum(~boat.hard_satisfied))


def test_terminal_constraints_keep_theta_updates_smaller(runs):
    """The paper: without terminal constraints the theta updates are larger.

    With the literal Lemma 2, alpha grows by ||H_x delta theta||_P with every update (to ~50
    alpha_bar), so the terminal set soon stops binding and the two runs differ mainly in how far
    the prediction misses theta (V_o); with alpha capped at alpha_bar, terminal constraints also
    cut the number of updates (13 against 23 when last measured; asserted: by a third at least).
    """
    with_tc = runs["wind"].log.agent(0)
    without = runs["wind-no-terminal"].log.agent(0)
    assert np.nanmax(without.V_o) > 1.5 * np.nanmax(with_tc.V_o)
    assert runs["wind-no-terminal"].summary["theta_updates"] >= runs["wind"].summary[
        "theta_updates"]
    capped = runs["wind-capped"].summary
    assert capped["agents"][0]["alpha_max"] <= capped["agents"][0]["alpha_bar"] + 1e-12
    assert 1.5 * capped["theta_updates"] < runs["wind-no-terminal"].summary["theta_updates"]


def test_lemma2_alpha_is_recorded_and_flagged(runs):
    quad = runs["wind"].log.agent(0)
    alpha = quad.alpha
    assert np.all(np.diff(alpha) >= -1e-12)  # lemma 2 only grows alpha
    assert np.array_equal(quad.alpha_exceeds, alpha > quad.alpha_bar)
    assert quad.alpha_exceeds.any()


def test_sequential_messages_reach_the_other_agent_in_the_same_step(runs):
    log = runs["wind"].log
    msgs = log.messages
    for k, sender, theta in zip(msgs.step, msgs.sender, msgs.theta, strict=True):
        if sender == 0:
            np.testing.assert_allclose(log.agent(1).theta[k], theta)


def test_run_directory_is_loadable(runs):
    out = runs["wind"].out_dir
    run = load_run(out)
    assert len(run.steps) == run.summary["steps"]
    assert run.log.agent(0).x.shape == (run.summary["steps"] + 1, 9)
    assert run.log.messages.theta.shape == (run.summary["messages_sent"], 3)
    assert sum(len(s["messages"]) for s in run.steps) == run.summary["messages_sent"]
    for key in ("scenario", "rendezvous", "rendezvous_time", "landed", "landing_offset_xy",
                "steps", "theta_initial", "theta_final", "theta_updates", "messages_sent",
                "messages_periodic", "feasible_all_steps", "terminal_violated_steps",
                "fallback_steps", "max_constraint_violation", "step_ms", "agents"):
        assert key in run.summary
    assert set(run.summary["step_ms"]) == {"median", "p99", "max"}
    assert max_theta_excursion(run.log, run.summary["theta_initial"]) > 0.2


def test_parallel_mode_keeps_the_agents_in_agreement():
    r = run_scenario(builtin("wind").replace(mode="parallel", duration=12.0))
    quad, boat = r.log.agents
    assert r.summary["rendezvous"] and r.summary["landed"]
    # one step after any message, both agents hold the same theta
    for k in np.unique(r.log.messages.step):
        if k + 1 < len(quad.theta):
            np.testing.assert_allclose(quad.theta[k + 1], boat.theta[k + 1])


def test_solver_settings_reach_every_agent():
    """``run_scenario(solver_settings=...)`` configures each agent's backend: an iteration cap
    of 1 leaves the quadcopter's QPs unsolved (fallbacks), a bad name is a clear error."""
    from ltv_mpc import ConfigError

    short = builtin("nominal").replace(duration=0.3)
    capped = run_scenario(short, solver="osqp", solver_settings={"max_iter": 1})
    assert capped.summary["fallback_steps"] > 0
    assert run_scenario(short, solver="osqp").summary["fallback_steps"] == 0
    # the default hybrid hands the QPs OSQP leaves unsolved to its interior point
    assert run_scenario(short, solver="osqp_ipm",
                        solver_settings={"max_iter": 1}).summary["fallback_steps"] == 0
    for solver in ("osqp", "osqp_ipm"):
        with pytest.raises(ConfigError, match="solver_settings"):
            run_scenario(short, solver=solver, solver_settings={"not_an_osqp_setting": 1})


def test_settings_by_kind_reach_only_that_vehicle_and_are_recorded(tmp_path):
    """Per-kind settings configure the agents of that kind only, over ``solver_settings``,
    which is over the vehicle's tuned defaults; ``summary.json`` records each agent's effective
    settings, numbers as numbers."""
    from ltv_mpc import Boat, ConfigError
    from ltv_mpc.solvers.osqp_ import DEFAULT_SETTINGS

    short = builtin("nominal").replace(duration=0.3)
    # an iteration cap of 1 for everyone, lifted again for the boat (a key of both levels),
    # whose tuned scaling is also overridden: only the quadcopter's QPs stay unsolved
    r = run_scenario(short, out_dir=tmp_path, solver="osqp", solver_settings={"max_iter": 1},
                     settings_by_kind={"boat": {"max_iter": np.int64(4000), "scaling": 1}})
    quad, boat = r.summary["agents"]
    assert (quad["kind"], boat["kind"]) == ("quadcopter", "boat")
    assert quad["fallback_steps"] > 0 and boat["fallback_steps"] == 0
    assert quad["solver_settings"] == {**DEFAULT_SETTINGS, "max_iter": 1}
    assert boat["solver_settings"] == {**DEFAULT_SETTINGS, **Boat.solver_settings["osqp"],
                                       "max_iter": 4000, "scaling": 1}
    saved = load_run(tmp_path).summary["agents"]
    assert [a["solver_settings"] for a in saved] == [quad["solver_settings"],
                                                    boat["solver_settings"]]
    assert type(saved[1]["solver_settings"]["max_iter"]) is int
    with pytest.raises(ConfigError, match=r"settings_by_kind.*'submarine'.*boat, quadcopter"):
        run_scenario(short, settings_by_kind={"submarine": {}})
    with pytest.raises(ConfigError, match=r"settings_by_kind\['boat'\].*a mapping"):
        run_scenario(short, settings_by_kind={"boat": 3})
