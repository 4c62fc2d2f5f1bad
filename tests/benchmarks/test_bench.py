"""The benchmark's statistics, cost accumulation and JSON schema (no timing thresholds)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ltv_mpc import Quadcopter
from sim.bench.bench import (
    BenchConfig,
    bench_command,
    closed_loop_cost,
    compare,
    deadline_misses,
    format_table,
    public,
    run_bench,
    step_stats,
)
from sim.scenario import load_scenario


def test_step_stats_against_numpy() -> None:
    values = np.arange(1.0, 101.0)
    stats = step_stats(np.append(values, np.nan))
    assert stats == pytest.approx({"median": 50.5, "p90": np.percentile(values, 90),
                                   "p99": np.percentile(values, 99), "max": 100.0})


def test_step_stats_empty_is_nan() -> None:
    assert all(np.isnan(v) for v in step_stats([]).values())


def test_deadline_misses_counts_strictly_slower_steps() -> None:
    assert deadline_misses([5.0, 10.0, 10.5, 150.0], 100.0, 10.0) == {
        "period_100ms": 1, "budget_10ms": 2}


def test_closed_loop_cost_by_hand() -> None:
    """Two steps of a quadcopter toward two different thetas, computed by hand."""
    model = Quadcopter()
    thetas = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    x_bar0, u_bar0 = model.steady_state(thetas[0])
    x_bar1, u_bar1 = model.steady_state(thetas[1])
    X = np.vstack([x_bar0, x_bar1, x_bar1])  # final state ignored
    X[0, 0] += 2.0  # ||dx||_Q^2 = q0 * 4
    X[1, 2] += 1.0  # ||dx||_Q^2 = q2 * 1
    U = np.vstack([u_bar0, u_bar1])
    U[1, 3] += 0.5  # ||du||_R^2 = r3 * 0.25
    Q = [30.0, 30.0, 6.0, 1, 1, 1, 1, 1, 1]
    R = [1.0, 1.0, 1.0, 2.0]
    dt = 0.1
    expected = dt * (30.0 * 4.0) + dt * (6.0 * 1.0 + 2.0 * 0.25)
    assert closed_loop_cost(model, X, U, thetas, Q, R, dt) == pytest.approx(expected)
    # a fixed theta broadcasts; full matrices equal their diagonals
    fixed = closed_loop_cost(model, X, U, thetas[0], np.diag(Q), np.diag(R), dt)
    x_bar, u_bar = model.steady_state(thetas[0])
    by_hand = dt * sum(float((X[k] - x_bar) @ np.diag(Q) @ (X[k] - x_bar)
                             + (U[k] - u_bar) @ np.diag(R) @ (U[k] - u_bar)) for k in range(2))
    assert fixed == pytest.approx(by_hand)


def test_compare_ratios() -> None:
    rec = {"agent": "quadcopter", "loop": "single-agent", "step_ms": {"median": 2.0},
           "closed_loop_cost": 110.0, "speedup": {}, "cost_gap_pct": {}}
    scen = {**rec, "loop": "scenario", "speedup": {}, "cost_gap_pct": {}}
    base = {"name": "ipopt_nmpc", "agent": "quadcopter", "step_ms": {"median": 10.0},
            "closed_loop_cost": 100.0}
    other = {**base, "agent": "boat"}
    compare([rec, scen], [base, other])
    assert rec["speedup"] == {"ipopt_nmpc": pytest.approx(5.0)}
    assert rec["cost_gap_pct"] == {"ipopt_nmpc": pytest.approx(10.0)}
    assert scen["speedup"] == {"ipopt_nmpc": pytest.approx(5.0)} and scen["cost_gap_pct"] == {}


def test_repeats_pool_and_per_step_minimum() -> None:
    from sim.bench.baselines import ClosedLoopRun
    from sim.bench.bench import _loop_record, single_agent_setups

    scenario = load_scenario("nominal")
    setup = single_agent_setups(scenario)[0]
    cfg = BenchConfig(scenario=scenario, backends=("osqp",), horizons=(10,), single_steps=4,
                      scaling_steps=3, repeats=2)
    X = np.tile(setup.x0, (5, 1))
    U = np.zeros((4, setup.model.nu))

    def run(total_ms: list[float]) -> ClosedLoopRun:
        t = np.array(total_ms)
        return ClosedLoopRun(states=X, inputs=U, iterations=np.array([9, 3, 2, 2]),
                             success=np.ones(4, bool), linearize_ms=0.1 * t, solve_ms=0.8 * t,
                             total_ms=t, slack=np.zeros(4), status=np.array(["solved"] * 4))

    rec = _loop_record(setup, "fake", [run([50.0, 1.0, 5.0, 3.0]), run([60.0, 4.0, 2.0, 3.0])],
                       cfg, None)
    # the first (cold-start) step of each repeat is left out; the rest is pooled
    assert rec["step_ms"] == step_stats([1.0, 5.0, 3.0, 4.0, 2.0, 3.0])
    assert rec["step_ms_min_of_repeats"] == step_stats([1.0, 2.0, 3.0])
    assert rec["first_step_ms"] == pytest.approx(55.0)
    assert rec["repeats"] == 2 and rec["cost_spread"] == 0.0
    assert rec["phases_ms"]["solve"] == pytest.approx(0.8 * 3.0)


def test_scenario_repeats_pool_and_per_step_minimum(blank_run_log) -> None:
    """The scenario records pool the repeats of the run and take the per-step minimum."""
    from types import SimpleNamespace

    from sim.bench.bench import PHASES, scenario_records

    scenario = load_scenario("nominal")
    cfg = BenchConfig(scenario=scenario, backends=("osqp",), horizons=(10,), single_steps=4,
                      scaling_steps=3, repeats=2)

    def run(agent_ms: list[float], iterations: list[int]) -> SimpleNamespace:
        log = blank_run_log([spec.kind for spec in scenario.agents], len(agent_ms))
        ms = np.array(agent_ms)
        timing = {**{p: 0.25 * ms for p in PHASES}, "agent": ms}
        agents = tuple(replace(trace, timing=replace(trace.timing, **timing),
                               iterations=np.array(iterations),
                               theta=np.ones((len(agent_ms), 3))) for trace in log.agents)
        return SimpleNamespace(log=replace(log, agents=agents), summary={"landed": True})

    recs = scenario_records(cfg, "fake", [run([50.0, 1.0, 5.0, 3.0], [9, 3, 2, 2]),
                                          run([60.0, 4.0, 2.0, 3.0], [9, 3, 2, 2])])
    for rec in recs:
        assert rec["repeats"] == 2
        assert rec["step_ms"] == step_stats([1.0, 5.0, 3.0, 4.0, 2.0, 3.0])
        assert rec["step_ms_min_of_repeats"] == step_stats([1.0, 2.0, 3.0])
        assert rec["first_step_ms"] == pytest.approx(55.0)
        assert rec["phases_ms"]["solve"] == pytest.approx(0.25 * 3.0)
    # repeats that made different iterations are not the same run: no per-step minimum
    recs = scenario_records(cfg, "fake", [run([50.0, 1.0, 5.0, 3.0], [9, 3, 2, 2]),
                                          run([60.0, 4.0, 2.0, 3.0], [9, 3, 3, 2])])
    assert all("step_ms_min_of_repeats" not in r for r in recs)


@pytest.fixture(scope="module")
def tiny_doc() -> dict:
    """A tiny run: 0.5 s of the nominal scenario, two backends, short loops."""
    scenario = load_scenario("nominal").replace(duration=0.5)
    cfg = BenchConfig(scenario=scenario, backends=("osqp", "clarabel"), horizons=(10,),
                      single_steps=4, scaling_steps=3, scaling_backends=("osqp",))
    return run_bench(cfg, log=lambda *_: None)


RECORD_KEYS = {"agent", "backend", "step_ms", "phases_ms", "iterations", "deadline_misses",
               "closed_loop_cost", "landed", "speedup", "cost_gap_pct", "tail",
               "speedup_quoted"}


def test_json_schema_of_a_tiny_run(tiny_doc: dict) -> None:
    doc = json.loads(json.dumps(public(tiny_doc)))
    assert {"machine", "scenario", "baselines", "records", "scaling"} <= set(doc)
    assert {"cpu", "cores", "python", "versions"} <= set(doc["machine"])
    assert {"numpy", "scipy", "osqp", "clarabel", "qpsolvers", "casadi"} <= set(
        doc["machine"]["versions"])
    assert doc["scenario"]["name"] == "nominal"
    scen = [r for r in doc["records"] if r["loop"] == "scenario"]
    assert {(r["agent"], r["backend"]) for r in scen} == {
        (a, b) for a in ("quadcopter", "boat") for b in ("osqp", "clarabel")}
    for r in doc["records"]:
        assert set(r) >= RECORD_KEYS
        assert set(r["step_ms"]) == {"median", "p90", "p99", "max"}
        assert set(r["phases_ms"]) == {"linearize", "assemble", "solve", "trigger"} or (
            r["loop"] == "single-agent" and {"linearize", "assemble", "solve"} <= set(
                r["phases_ms"]))
        assert {"median", "max"} == set(r["iterations"])
        assert r["closed_loop_cost"] > 0
        assert not any(k.startswith("_") for k in r)
        tail = r["tail"]
        # the tail counts the pooled steps of the statistics, classified by the run's flags
        assert tail["of_steps"] == r["repeats"] * (r["steps"] - 1)
        expected = ({"negotiating", "theta_moved", "cuts_resolved"} if r["loop"] == "scenario"
                    else {"cuts_resolved"})
        assert set(tail["where"]) == expected | {"none_of_these"}
        assert len(tail["k"]) <= tail["steps_above"] <= tail["of_steps"]
        assert all(0 < k < r["steps"] for k in tail["k"])
    for b in doc["baselines"]:
        assert {"name", "agent", "step_ms", "closed_loop_cost", "landed", "family",
                "constraints", "tail", "terminal_dropped_steps"} <= set(b)
        assert {"median", "p99", "max"} <= set(b["step_ms"])
        assert b["constraints"] and all(isinstance(c, str) for c in b["constraints"])
    if doc["baselines"]:
        names = {b["name"] for b in doc["baselines"]}
        assert {"ipopt_nmpc", "ipopt_nmpc_tol1e-06", "qpmpc_daqp"} <= names
        qpmpc = next(b for b in doc["baselines"] if b["family"] == "qpmpc")
        assert any("no speed norm" in c for c in qpmpc["constraints"])
        single = [r for r in doc["records"] if r["loop"] == "single-agent"]
        assert all("ipopt_nmpc" in r["speedup"] for r in single)
        for r in single:
            quoted = r["speedup_quoted"]["ipopt"]
            assert quoted["ratio"] == min(r["speedup"][n] for n in names if "ipopt" in n)
    threads = doc["machine"]["threads"]
    assert threads["threads"] == 1 and threads["libraries"]
    assert all(lib["num_threads_after"] == 1 for lib in threads["libraries"])
    assert doc["anchor"]["skipped"] and doc["end_to_end"]["skipped"]
    assert [(r["N"], r["backend"]) for r in doc["scaling"]] == [(10, "osqp")]
    assert "step_ms_median" in doc["scaling"][0]
    assert "osqp" in format_table(tiny_doc)


def test_bench_command_rejects_unknown_backend(tmp_path: Path) -> None:
    from ltv_mpc.errors import ConfigError

    with pytest.raises(ConfigError, match="no_such_solver"):
        bench_command(["nominal", "--backends", "no_such_solver", "--json",
                       str(tmp_path / "b.json")])


def test_bench_command_json_to_stdout_only(capfd: pytest.CaptureFixture[str]) -> None:
    """``--json -``: stdout is exactly one JSON document; the table goes to stderr."""
    code = bench_command(["nominal", "--duration", "0.3", "--backends", "osqp",
                          "--horizons", "10", "--no-baselines", "--no-anchor",
                          "--end-to-end-runs", "0", "--json", "-"])
    out, err = capfd.readouterr()
    doc = json.loads(out)
    assert code == 0 and {r["backend"] for r in doc["records"]} == {"osqp"}
    assert "step times in ms" in err and "benchmark wall time" in err
    assert not Path("-").exists()


def test_bench_command_writes_json(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    code = bench_command(["nominal", "--duration", "0.3", "--backends", "osqp",
                          "--horizons", "10", "--no-baselines", "--json", str(out)])
    doc = json.loads(out.read_text())
    assert code == 0 and doc["baselines"] == [] and doc["baselines_note"]
    assert {r["backend"] for r in doc["records"]} == {"osqp"}
    # --no-baselines skips the anchor and the end-to-end record too, saying so
    assert doc["anchor"]["skipped"] and "--no-baselines" in doc["anchor"]["reason"]
    assert doc["end_to_end"]["skipped"] and "--no-baselines" in doc["end_to_end"]["reason"]


def test_report_renders_the_json(tiny_doc: dict) -> None:
    """The page's figures are the JSON's, formatted; skipped records say why."""
    from sim.bench.report import render_markdown

    doc = json.loads(json.dumps(public(tiny_doc)))
    md = render_markdown(doc, "tiny.json")
    for heading in ("### Machine", "### Scenario loop", "### Single-agent loop",
                    "### What each baseline solves", "### Anchor", "### End to end"):
        assert heading in md
    for r in doc["records"]:
        st = r["step_ms"]
        assert (f"| {r['agent']} | {r['backend']} | {st['median']:.2f} | {st['p90']:.2f} | "
                f"{st['p99']:.2f} | {st['max']:.2f} |") in md
    assert doc["anchor"]["reason"] in md and doc["end_to_end"]["reason"] in md


def test_docs_benchmark_page_is_generated_from_the_saved_json() -> None:
    """docs/benchmark.md is `make docs-results` of docs/results/bench.json, not typed."""
    from sim.bench.report import render_markdown

    root = Path(__file__).resolve().parents[2]
    source = "docs/results/bench.json"
    doc = json.loads((root / source).read_text())
    assert (root / "docs" / "benchmark.md").read_text() == render_markdown(doc, source)
