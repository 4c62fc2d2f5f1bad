"""Issue 16's honest ratios and tail: pinning, IPOPT's slack weight and tolerances, the quoted
ratio, the baselines' constraints, the tail classification, the anchor and end-to-end plumbing.

Plumbing and mathematics only: no timing is asserted.
"""

from __future__ import annotations

import os
import sys
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.linalg

from ltv_mpc import ConfigError, MPCOptions
from sim.bench.bench import (
    BenchConfig,
    StepFlags,
    controller_slack_weight,
    quoted_speedups,
    single_agent_setups,
)
from sim.bench.tail import pooled_tail, tail_summary
from sim.scenario import load_scenario


# -- tail ------------------------------------------------------------------------------------
def test_tail_summary_classifies_slow_steps() -> None:
    ms = np.array([0.3, 1.5, 0.9, 2.0, 1.0, 4.0, 0.2])
    flags = {"negotiating": [1, 1, 1, 0, 0, 0, 0], "theta_moved": [0, 1, 0, 1, 0, 0, 0],
             "cuts_resolved": [0, 0, 0, 1, 1, 0, 0]}
    tail = tail_summary(ms, flags, threshold_ms=1.0)
    # slow (> 1 ms, strictly): steps 1, 3 and 5; step 4 at exactly 1 ms is not
    assert tail["steps_above"] == 3 and tail["of_steps"] == 7 and tail["k"] == [1, 3, 5]
    assert tail["where"] == {"negotiating": 1, "theta_moved": 2, "cuts_resolved": 1,
                             "none_of_these": 1}
    assert tail_summary(ms)["where"] == {"none_of_these": 3}
    with pytest.raises(ValueError, match="theta_moved"):
        tail_summary(ms, {"theta_moved": [True]})


def test_pooled_tail_skips_each_first_step_and_keeps_step_indices() -> None:
    repeats = [[9.0, 0.5, 3.0], [8.0, 2.0, 0.1]]
    flags = [{"cuts_resolved": [True, False, True]}, {"cuts_resolved": [True, False, False]}]
    tail = pooled_tail(repeats, flags)
    assert tail["of_steps"] == 4 and tail["steps_above"] == 2
    assert tail["k"] == [1, 2]  # step 2 of the first repeat, step 1 of the second
    assert tail["where"] == {"cuts_resolved": 1, "none_of_these": 1}


def test_step_flags_from_reports() -> None:
    """theta_moved: the OCP's theta changed since the last step, or the agent moved it."""
    def report(theta: list[float], updated: bool, resolves: int) -> SimpleNamespace:
        return SimpleNamespace(theta=np.array(theta), updated=updated,
                               plan=SimpleNamespace(terminal=SimpleNamespace(resolves=resolves)))

    flags = StepFlags()
    steps = [(True, [report([0, 0, 0], False, 0), report([0, 0, 0], True, 2)]),
             (True, [report([1, 0, 0], False, 0), report([1, 0, 0], False, 0)]),
             (False, [report([1, 0, 0], False, 1), report([1, 0, 0], False, 0)])]
    for negotiating, reports in steps:
        flags(SimpleNamespace(negotiating=negotiating, reports=reports))
    a0, a1 = flags.agent(0), flags.agent(1)
    np.testing.assert_array_equal(a0["negotiating"], [True, True, False])
    np.testing.assert_array_equal(a0["theta_moved"], [False, True, False])
    np.testing.assert_array_equal(a1["theta_moved"], [True, True, False])
    np.testing.assert_array_equal(a0["cuts_resolved"], [False, False, True])
    np.testing.assert_array_equal(a1["cuts_resolved"], [True, False, False])


# -- thread pinning --------------------------------------------------------------------------
def test_pinning_is_applied_recorded_and_undone() -> None:
    from threadpoolctl import threadpool_info

    from sim.bench.threads import THREAD_ENV, pinned_threads, refresh

    saved_env = {n: os.environ.get(n) for n in THREAD_ENV}
    before = {p["filepath"]: p["num_threads"] for p in threadpool_info()}
    with pinned_threads(1) as record:
        assert all(p["num_threads"] == 1 for p in threadpool_info())
        assert all(os.environ[n] == "1" for n in THREAD_ENV)
        rows = refresh(record)["libraries"]
    assert rows and all(r["num_threads_after"] == 1 for r in rows)
    for r in rows:
        if r["filepath"] in before:
            assert r["num_threads_before"] == before[r["filepath"]]
    assert {p["filepath"]: p["num_threads"] for p in threadpool_info()
            if p["filepath"] in before} == before
    assert {n: os.environ.get(n) for n in THREAD_ENV} == saved_env


# -- the baselines' configuration ------------------------------------------------------------
def test_ipopt_gets_the_controllers_slack_weight_and_both_tolerances() -> None:
    pytest.importorskip("casadi")
    from sim.bench.bench import IPOPT_TOLERANCES, ipopt_baselines

    scenario = load_scenario("nominal")
    cfg = BenchConfig(scenario=scenario, backends=("osqp",), horizons=(10,), single_steps=3,
                      scaling_steps=1)
    setup = single_agent_setups(scenario)[0]
    assert controller_slack_weight() == MPCOptions().slack_weight
    solvers = ipopt_baselines(cfg, setup)
    assert set(solvers) == {"ipopt_nmpc", "ipopt_nmpc_tol1e-06"}
    assert [s.ipopt_options["tol"] for s in solvers.values()] == list(IPOPT_TOLERANCES)
    assert all(s.slack_weight == MPCOptions().slack_weight for s in solvers.values())


def test_quoted_speedup_is_against_the_fastest_of_a_family() -> None:
    record = {"agent": "quadcopter", "step_ms": {"median": 0.5}}
    baselines = [
        {"name": "ipopt_nmpc", "family": "ipopt", "agent": "quadcopter",
         "step_ms": {"median": 6.0}},
        {"name": "ipopt_nmpc_tol1e-06", "family": "ipopt", "agent": "quadcopter",
         "step_ms": {"median": 5.0}},
        {"name": "qpmpc_daqp", "family": "qpmpc", "agent": "quadcopter",
         "step_ms": {"median": 2.0}},
        {"name": "ipopt_nmpc", "family": "ipopt", "agent": "boat", "step_ms": {"median": 1.0}},
    ]
    assert quoted_speedups(record, baselines) == {
        "ipopt": {"against": "ipopt_nmpc_tol1e-06", "ratio": pytest.approx(10.0)},
        "qpmpc": {"against": "qpmpc_daqp", "ratio": pytest.approx(4.0)}}


def test_qpmpc_terminal_polytope_holds_or_is_dropped() -> None:
    """Near theta the QP plan ends in the polytope; from 5 m up it is dropped (infeasible)."""
    pytest.importorskip("qpmpc")
    pytest.importorskip("daqp")
    from sim.bench.baselines import QpmpcLTV
    from sim.bench.bench import _mpc
    from terminal_sets import inner_polytope

    scenario = load_scenario("nominal")
    setup = single_agent_setups(scenario)[0]
    ref = _mpc(scenario, setup, "osqp", round(scenario.horizon / scenario.dt))
    poly = inner_polytope(ref.P_terminal)
    ctrl = QpmpcLTV(setup.model, horizon=scenario.horizon, dt=scenario.dt,
                    Q=setup.spec.Q_diagonal, R=setup.spec.R_diagonal, P=ref.P_terminal,
                    terminal_polytope=(poly.H, poly.h), alpha=ref.alpha_bar)
    x_bar, _ = setup.model.steady_state(setup.theta)
    near = x_bar.copy()
    near[:3] += [0.05, -0.05, 0.05]
    plan = ctrl.solve(near, setup.theta)
    assert plan.status == "solved"
    assert np.all(poly.H @ (plan.states[-1] - x_bar) <= ref.alpha_bar * poly.h + 1e-6)
    ctrl.reset()
    far = ctrl.solve(setup.x0, setup.theta)  # 5 m up: the set is out of reach in one horizon
    assert far.success and far.status == "solved_without_terminal"
    assert np.any(poly.H @ (far.states[-1] - x_bar) > ref.alpha_bar * poly.h + 1e-6)


# -- anchor and end to end -------------------------------------------------------------------
def test_riccati_terminal_is_the_dare_of_the_augmented_weights() -> None:
    from sim.bench.anchor import lti_problem, riccati_terminal

    lti = lti_problem(load_scenario("nominal"))
    A, B, Q, R, rho = lti["A"], lti["B"], lti["Q"], lti["R"], 10.0
    P = riccati_terminal(A, B, Q, R, rho)
    expected = scipy.linalg.solve_discrete_are(A, B, Q + rho * np.eye(9), R + rho * np.eye(4))
    np.testing.assert_allclose(P, expected, rtol=1e-6, atol=1e-6)


def test_anchor_skips_cleanly_without_tinympc(monkeypatch: pytest.MonkeyPatch) -> None:
    from sim.bench.anchor import anchor_record

    monkeypatch.setitem(sys.modules, "tinympc", None)  # import tinympc now fails
    record = anchor_record("nominal", 3)
    assert record["skipped"] and "pip install --no-deps tinympc" in record["reason"]


def test_anchor_record_in_its_own_process() -> None:
    pytest.importorskip("tinympc")
    from sim.bench.anchor import anchor_record

    record = anchor_record("nominal", 3)
    assert not record["skipped"] and record["N"] == 30 and record["steps"] == 3
    for name in ("tinympc", "osqp_lti"):
        assert {"median", "p99", "max"} <= set(record[name]["step_ms"])
        assert record[name]["iterations"]["max"] >= 1
    assert record["first_input_difference"]["max"] >= 0.0


def test_end_to_end_plumbing_and_ratio() -> None:
    from sim.bench.end_to_end import interleaved_walls, timed, wall_record

    calls: list[int] = []
    cmd = [sys.executable, "-c", "pass"]
    walls = interleaved_walls({"a": lambda r: calls.append(r) or cmd, "b": lambda r: cmd}, 2)
    assert calls == [-1, 0, 1]  # one untimed warm-up, then the timed runs
    assert {k: len(v) for k, v in walls.items()} == {"a": 2, "b": 2}
    rec = wall_record({"ours": [1.0, 3.0, 2.0], "theirs": [8.0, 4.0, 6.0]}, "ours", "theirs")
    assert rec["speedup"] == pytest.approx(3.0) and rec["runs"] == 3
    assert rec["wall_s"]["ours"]["median"] == 2.0
    with pytest.raises(RuntimeError, match="exited with 3"):
        timed([sys.executable, "-c", "raise SystemExit(3)"], None, 60.0)


def test_side_by_side_applies_each_candidate_to_its_agent_only():
    """``python -m sim.bench.tail``: the candidates' settings and options reach the chosen
    agent's controller (an iteration cap of 1 makes its QPs fail: fallbacks), the other
    agent and today's configuration are untouched, and the runs pool over the rounds."""
    from sim.bench.tail import main, side_by_side
    from sim.scenario import builtin

    short = builtin("nominal").replace(duration=0.5)
    today, capped, option = side_by_side(short, "quadcopter", [
        {"name": "today", "settings": {}, "options": {}},
        {"name": "capped", "settings": {"max_iter": 1}, "options": {},
         "controller": {"solver": "osqp"}},
        {"name": "budget", "settings": {}, "options": {"time_budget_ms": 1e-6}}], rounds=2)
    assert today["fallback_steps"] == 0 and capped["fallback_steps"] > 0
    assert today["rounds"] == 2 and today["tail"]["of_steps"] == 2 * 4
    assert today["iterations"]["same_every_round"]
    # a budget no solve can meet cuts every real-time step of the quadcopter (not the cold start)
    assert option["fallback_steps"] == 4 and option["iterations"]["sum"] == 0
    assert main(["--scenario", "nominal", '{"nmae": 1}']) == 2


def test_side_by_side_gives_the_candidates_solver_and_terminal_to_its_agent_only():
    """A candidate's ``solver`` and ``terminal`` reach the chosen agent's controller: with a
    budget of one ADMM iteration the hybrid hands its QPs to the interior point, whose
    iterations differ from OSQP's; the record keeps them; a bad value is one line."""
    from sim.bench.tail import _candidate, side_by_side
    from sim.scenario import builtin

    short = builtin("nominal").replace(duration=0.5)
    today, hybrid = side_by_side(short, "quadcopter", [
        {"name": "today", "settings": {}, "options": {}},
        {"name": "hybrid", "settings": {"admm_budget": 1}, "options": {},
         "controller": {"solver": "osqp_ipm", "terminal": "polytope"}}], rounds=1)
    assert hybrid["controller"] == {"solver": "osqp_ipm", "terminal": "polytope"}
    assert hybrid["fallback_steps"] == 0 and today["fallback_steps"] == 0
    assert hybrid["iterations"]["sum"] != today["iterations"]["sum"]
    with pytest.raises(ConfigError, match="candidate 2: solver must be a string"):
        _candidate('{"solver": 3}', 2)


@pytest.mark.parametrize(("argv", "field"), [
    (['{"solver": "IPM"}'], "solver"), (['{"solver": "ipm", "settings": {"eps": -1}}'], "eps"),
    (['{"settings": [1]}'], "settings must be a JSON object"),
    (['{"solver": "ipm", "colour": 1}'], "'colour'"), (["[1, 2]"], "candidate 0"),
    (["--agent", "drone", "{}"], "--agent"), (["--rounds", "0", "{}"], "--rounds"),
    (["--scenario", "nope", "{}"], "nope")])
def test_the_tail_tool_answers_bad_input_in_one_line(argv, field, capsys):
    from sim.bench.tail import main

    assert main(["--scenario", "nominal", *argv] if argv[0] != "--scenario" else argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("python -m sim.bench.tail: ") and field in err and "\n" not in err


def test_the_tail_tool_renders_into_the_named_block_only(tmp_path):
    """``--render JSON PAGE --block NAME`` writes the saved record between NAME's markers and
    leaves the other blocks as they were (the quadcopter's and the boat's records share a
    page); a name that is not letters, digits and dashes is a one-line error."""
    import json

    from sim.bench.tail import main

    record = {"command": "python -m sim.bench.tail --agent boat", "scenario": "wind",
              "agent": "boat", "load_average": [0.5, 0.5, 0.5], "pinning": {},
              "records": [{"name": "osqp", "rounds": 1,
                           "step_ms": {"median": 0.2, "p99": 0.5, "max": 0.6,
                                       "round_max": [0.6]},
                           "step_ms_min_of_rounds": None,
                           "iterations": {"sum": 10, "max": 3},
                           "tail": {"steps_above": 0, "of_steps": 5},
                           "landed": [True], "theta_updates": 0, "rendezvous_time": 6.6,
                           "touchdown_time": 6.7, "landing_offset_xy": 0.0075,
                           "fallback_steps": 0}]}
    saved, page = tmp_path / "boat.json", tmp_path / "page.md"
    saved.write_text(json.dumps(record))
    page.write_text("<!-- tail:begin -->\nquad\n<!-- tail:end -->\n"
                    "<!-- tail-boat:begin -->\nold\n<!-- tail-boat:end -->\n")
    assert main(["--render", str(saved), str(page), "--block", "tail-boat"]) == 0
    text = page.read_text()
    assert "quad" in text and "old" not in text and "| osqp | 0.200 / 0.50 / 0.60 |" in text
    assert main(["--render", str(saved), str(page), "--block", "a b"]) == 2


def test_the_tail_record_renders_each_candidate_over_the_first():
    """The ratios under the table are each candidate's median / p99 / max over the first
    candidate's, pooled and of the per-step minima; a missing minimum shows as a dash."""
    from sim.bench.tail import render

    def rec(name, median, p99, mx, fastest):
        return {"name": name, "rounds": 2,
                "step_ms": {"median": median, "p99": p99, "max": mx, "round_max": [mx, mx]},
                "step_ms_min_of_rounds": fastest, "iterations": {"sum": 1, "max": 1},
                "tail": {"steps_above": 0, "of_steps": 3}, "landed": [True, True],
                "theta_updates": 0, "rendezvous_time": 1.0, "touchdown_time": 1.1,
                "landing_offset_xy": 0.0, "fallback_steps": 0}

    record = {"command": "tail", "scenario": "wind", "agent": "quadcopter", "records": [
        rec("base", 1.0, 8.0, 10.0, {"median": 0.5, "p99": 4.0, "max": 5.0}),
        rec("new", 0.9, 2.0, 4.0, {"median": 0.6, "p99": 1.0, "max": 2.0}),
        rec("other", 2.0, 8.0, 5.0, None)]}
    text = render(record)
    assert "Over the first candidate's (`base`)" in text
    assert "| new | 0.90 / 0.25 / 0.40 | 1.20 / 0.25 / 0.40 |" in text
    assert "| other | 2.00 / 1.00 / 0.50 | - |" in text
    assert "Over the first" not in render({**record, "records": record["records"][:1]})
