"""Scenario wall time against the number of agents: generated ``pairs``-like fleets.

``python -m sim.bench.fleet [--pairs 1 2 4 8] [--repeats 3] [--json PATH]`` builds, for each
``n``, a scenario of ``n`` quadcopter-boat pairs (2n agents, n groups) whose approach paths
cross (:func:`pairs_scenario`), runs it for a fixed number of steps (``--duration``, short
enough that no lander touches down, so every agent works at every step), and records per
fleet size the median over repeats of:

* ``wall_s``: the run's wall time (``sim.runner.run_scenario``), the controllers' set-up
  included; the set-up alone is ``setup_s`` (from the phase callback);
* ``loop_s``: the sampling steps only;
* ``agent_step_ms``: the median over agents of each agent's median step (Algorithm 1's work
  of one agent at one step); the pairs are the same problem turned, but the iterations of a
  turned pair differ, so this median moves with the mix of problems;
* ``first_pair_step_ms``: the mean of the first pair's two median steps, the same problem in
  every fleet size (the same iterations), which should stay flat as the fleet grows;
* ``step_ms``: the median of all agents' work in one step, which should grow at most linearly.

Sizes are interleaved within each repeat, BLAS and OpenMP are pinned to one thread, and the
JSON carries the load average, so that ratios are read side by side.

``--evict-mb 2 8 32`` adds the cache experiment: the smallest fleet again, with a buffer of
each size written after every step, in the same repeats. If the first pair's step grows
with the buffer as it does with the fleet, that points to its data leaving the cache.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.models import Boat, Quadcopter
from ltv_mpc.solvers import DEFAULT_SOLVER
from sim.bench.blocks import render_block, writable
from sim.landing import LandingConfig
from sim.scenario import AgentSpec, Scenario


def pairs_scenario(n: int, *, duration: float = 3.0, solver: str = DEFAULT_SOLVER) -> Scenario:
    """``n`` quadcopter-boat pairs on a circle: quadcopter ``j`` starts at angle ``2 pi j/n``
    (radius 8 m, height 5 m) and lands on the boat that starts across the circle from it
    (radius 5 m, heading to the centre), so the approach paths cross near the centre. Every
    pair is the first one turned about the centre, so each agent has the same problem in every
    fleet size."""
    agents: list[AgentSpec] = []
    boats: list[AgentSpec] = []
    for j in range(n):
        a = 2 * math.pi * j / n + 0.3
        agents.append(AgentSpec(kind=Quadcopter.kind, weight=2 / 3, land_on=f"{Boat.kind}{j}",
                                position=(8 * math.cos(a), 8 * math.sin(a), 5.0)))
        b = a + math.pi + 0.4
        # heading to the centre: every boat the first one turned, like its quadcopter
        yaw = math.remainder(b + math.pi, 2 * math.pi)
        boats.append(AgentSpec(kind=Boat.kind, weight=4 / 3, yaw=yaw,
                               position=(5 * math.cos(b), 5 * math.sin(b), 0.0)))
    return Scenario(name=f"pairs-{2 * n}", agents=(*agents, *boats), duration=duration,
                    solver=solver, landing=LandingConfig(mode="guarded"))


def _one(s: Scenario, evict_mb: float = 0.0) -> dict[str, Any]:
    """One run's figures; with ``evict_mb``, a buffer of that size is written after every
    step (the work other agents' steps would do between two of one agent's)."""
    from sim.runner import run_scenario

    marks: dict[str, float] = {}
    buffer = np.zeros(int(evict_mb * 2**20) // 8) if evict_mb > 0 else None

    def phase(text: str) -> None:
        marks["loop" if text.startswith("running") else "setup"] = time.perf_counter()

    def evict(_info: Any) -> None:
        assert buffer is not None  # passed only with a buffer
        np.add(buffer, 1.0, out=buffer)

    t0 = time.perf_counter()
    result = run_scenario(s, on_phase=phase, on_step=None if buffer is None else evict)
    t1 = time.perf_counter()
    summary = result.summary
    per_agent = [row["step_ms"]["median"] for row in summary["agents"]]
    n = len(per_agent) // 2
    # two phases of compiled work of a fixed size: they grow only if the data got slower
    phases = {key: 0.5 * sum(float(np.median(getattr(result.log.agents[i].timing, key)[1:]))
                             for i in (0, n)) for key in ("assemble", "in_solver")}
    return {"wall_s": t1 - t0, "setup_s": marks["loop"] - t0, "loop_s": t1 - marks["loop"],
            "agent_step_ms": float(np.median(per_agent)),
            "first_pair_step_ms": 0.5 * (per_agent[0] + per_agent[n]),
            "first_pair_assemble_ms": phases["assemble"],
            "first_pair_in_solver_ms": phases["in_solver"],
            "agent_step_ms_max": float(np.max(per_agent)),
            "step_ms": summary["step_ms"]["median"], "steps": summary["steps"],
            "touchdowns": sum(r["touchdown_time"] is not None for r in summary["landers"])}


def cpu_caches() -> dict[str, str]:
    """The data caches of CPU 0 as Linux reports them (``L1``, ``L2``, ``L3``: size and the CPUs
    sharing it, e.g. ``"1024K, CPUs 0"``); empty where ``/sys`` does not say."""
    out: dict[str, str] = {}
    for index in sorted(Path("/sys/devices/system/cpu/cpu0/cache").glob("index*")):
        try:
            kind = (index / "type").read_text().strip()
            if kind == "Instruction":
                continue
            level = (index / "level").read_text().strip()
            size = (index / "size").read_text().strip()
            shared = (index / "shared_cpu_list").read_text().strip()
        except OSError:
            continue
        out[f"L{level}"] = f"{size}, CPUs {shared}"
    return out


def fleet_record(pairs: Sequence[int], *, repeats: int = 3, duration: float = 3.0,
                 solver: str = DEFAULT_SOLVER, evict_mb: Sequence[float] = ()) -> dict[str, Any]:
    """The scaling record: one row per fleet size, medians over interleaved repeats.

    With ``evict_mb``, also one row per size of the smallest fleet run with a buffer of that
    many MiB written after every step (``evicted``), interleaved with the others: how much
    its agents' step grows once their data has left the cache, as in a larger fleet.
    """
    from sim.bench.threads import pinned_threads

    pairs = sorted(set(pairs))  # the smallest first: the ratios are to it
    with pinned_threads(1) as pinned:
        scenarios = {n: pairs_scenario(n, duration=duration, solver=solver) for n in pairs}
        _one(pairs_scenario(1, duration=0.2, solver=solver))  # compile / load the kernels
        runs: dict[int, list[dict[str, Any]]] = {n: [] for n in pairs}
        evicted: dict[float, list[dict[str, Any]]] = {mb: [] for mb in evict_mb}
        for _ in range(repeats):
            for n in pairs:
                runs[n].append(_one(scenarios[n]))
            for mb in evict_mb:
                evicted[mb].append(_one(scenarios[pairs[0]], evict_mb=mb))
    rows = []
    for n in pairs:
        keys = runs[n][0].keys()
        row = {"agents": 2 * n, "groups": n,
               **{k: float(np.median([r[k] for r in runs[n]])) for k in keys}}
        rows.append(row)
    base = rows[0]
    for row in rows:
        scale = row["agents"] / base["agents"]
        row["loop_ratio"] = row["loop_s"] / base["loop_s"]
        row["loop_ratio_per_agent"] = row["loop_ratio"] / scale
        row["agent_step_ratio"] = row["agent_step_ms"] / base["agent_step_ms"]
        row["first_pair_ratio"] = row["first_pair_step_ms"] / base["first_pair_step_ms"]
    evicted_rows = []
    for mb, rs in evicted.items():
        row = {k: float(np.median([r[k] for r in rs])) for k in rs[0]}
        evicted_rows.append({**row, "agents": base["agents"], "evict_mb": mb,
                             "first_pair_ratio": row["first_pair_step_ms"]
                             / base["first_pair_step_ms"]})
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    return {"solver": solver, "duration_s": duration, "repeats": repeats, "rows": rows,
            "evicted": evicted_rows, "load_average": list(load) if load else None,
            "threads": pinned, "caches": cpu_caches()}


def _phases(row: dict[str, Any]) -> str:
    """``assemble / in_solver`` of the first pair, ms (records before they were kept: -)."""
    if "first_pair_assemble_ms" not in row:
        return "-"
    return f"{row['first_pair_assemble_ms']:.4f} / {row['first_pair_in_solver_ms']:.3f}"


def render(doc: dict[str, Any]) -> str:
    """The Markdown table of a record (``docs/fleets.md`` embeds it)."""
    if not isinstance(doc, dict) or not doc.get("rows"):
        raise ValueError("expected a fleet-scaling record with rows")
    lines = [f"Fleets of `pairs`-like scenarios, {doc['duration_s']:g} s of closed loop each "
             f"({doc['solver']}), medians of {doc['repeats']} interleaved repeats; load average "
             f"at the end {', '.join(f'{v:.2f}' for v in doc['load_average'] or [])}.",
             "",
             "| agents | groups | loop s | loop / smallest | per agent | agent step ms "
             "(median of medians) | first pair's step ms | first pair / smallest | "
             "its assemble / in-solver ms | all agents' step ms |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in doc["rows"]:
        lines.append(f"| {r['agents']:.0f} | {r['groups']:.0f} | {r['loop_s']:.2f} | "
                     f"{r['loop_ratio']:.2f}x | {r['loop_ratio_per_agent']:.2f}x | "
                     f"{r['agent_step_ms']:.3f} | {r['first_pair_step_ms']:.3f} | "
                     f"{r['first_pair_ratio']:.2f}x | {_phases(r)} | {r['step_ms']:.2f} |")
    if doc.get("evicted"):
        caches = "; ".join(f"{k} {v}" for k, v in (doc.get("caches") or {}).items())
        lines += ["", "The smallest fleet again, with a buffer written after every step "
                      "(its agents' data then leaves the cache, as other agents' steps make "
                      "it do in a larger fleet; `--evict-mb`), in the same repeats"
                  + (f". The machine's data caches (CPU 0): {caches}." if caches else ":"),
                  "",
                  "| agents | buffer written per step (MiB) | first pair's step ms | "
                  "first pair / smallest | its assemble / in-solver ms |", "|---|---|---|---|---|"]
        for r in doc["evicted"]:
            lines.append(f"| {r['agents']:.0f} | {r['evict_mb']:g} | "
                         f"{r['first_pair_step_ms']:.3f} | {r['first_pair_ratio']:.2f}x | "
                         f"{_phases(r)} |")
    return "\n".join(lines) + "\n"


BEGIN, END = "<!-- fleet-scaling:begin -->", "<!-- fleet-scaling:end -->"


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: measure, print the table, optionally save the JSON and render a page."""
    parser = argparse.ArgumentParser(prog="python -m sim.bench.fleet", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pairs", type=int, nargs="+", default=[1, 2, 4, 8],
                        help="fleet sizes in pairs (agents = 2 x pairs; default 1 2 4 8)")
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats (3)")
    parser.add_argument("--duration", type=float, default=3.0,
                        help="simulated seconds per run (default 3: no touchdown)")
    parser.add_argument("--solver", default=DEFAULT_SOLVER,
                        help=f"backend (default {DEFAULT_SOLVER})")
    parser.add_argument("--evict-mb", type=float, nargs="+", default=[], metavar="MIB",
                        help="also run the smallest fleet with a buffer of each size written "
                             "after every step (the cache experiment)")
    parser.add_argument("--json", type=Path, help="save the record here")
    parser.add_argument("--render", type=Path, nargs=2, metavar=("JSON", "PAGE"),
                        help="only render the saved record JSON into PAGE's fleet-scaling block")
    args = parser.parse_args(argv)
    if args.render is not None:
        problem = render_block(args.render[0], args.render[1], BEGIN, END, render)
        if problem is not None:
            print(f"sim.bench.fleet: --render: {problem}", file=sys.stderr)
            return 2
        return 0
    checks = [("--pairs", n, n >= 1, "an integer >= 1") for n in args.pairs]
    checks += [("--repeats", args.repeats, args.repeats >= 1, "an integer >= 1"),
               ("--duration", args.duration, args.duration > 0, "a positive number of seconds")]
    checks += [("--evict-mb", mb, mb > 0, "a positive size in MiB") for mb in args.evict_mb]
    for flag, value, ok, expected in checks:
        if not ok:
            print(f"sim.bench.fleet: {flag}: got {value:g}, expected {expected}", file=sys.stderr)
            return 2
    from ltv_mpc import available_backends

    if args.solver not in available_backends():
        print(f"sim.bench.fleet: --solver: got {args.solver!r}, expected one of "
              f"{', '.join(available_backends())}", file=sys.stderr)
        return 2
    problem = None if args.json is None else writable(args.json)
    if problem is not None:
        print(f"sim.bench.fleet: --json: {problem}", file=sys.stderr)
        return 2
    doc = fleet_record(args.pairs, repeats=args.repeats, duration=args.duration,
                       solver=args.solver, evict_mb=args.evict_mb)
    if args.json is not None:
        args.json.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
    print(render(doc), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())
