"""The landers' step times over the campaign's gusts, backend against backend, run by run.

Issue 16 asks for its tail figures (the quadcopter's worst step and p99 per run, the median)
also over the ``campaign``'s random scenarios, not only over ``wind``. This draws the
campaign's scenarios (``sim.campaign.draw_scenario``, the same as ``ltv-mpc campaign --seed``)
and keeps those with a wind and no injected solver fault (faults make steps fail on purpose;
their fallbacks say nothing about the solver). Each kept run is simulated once per backend,
the backends interleaved run by run, with BLAS and OpenMP pinned to one thread. Per run and
lander it records the median, p99 and maximum of the lander's step times (the first step, the
cold start, left out), and whether it landed and after how many theta updates.

Usage::

    python -m benchmarks.campaign_tail [--runs 100] [--seed 0] [--backends osqp,ipm,osqp_ipm]
                                       [--candidate JSON ...] [--json FILE]
    python -m benchmarks.campaign_tail --render JSON PAGE

A ``--candidate`` is a backend with settings, a JSON object ``{"name": ..., "solver": ...,
"settings": {...}}`` (the settings go to every agent's backend, over the vehicle's); it runs
after the ``--backends``, interleaved with them like them.

It prints, per backend, the median over the runs of each statistic, the share of runs whose
worst step is within 2.5 ms and whose p99 is within 1.5 ms (issue 16's targets; one run is
one sample, so a preempted step counts), and the landing figures. The saved JSON records the
command and the load average after the run; ``--render`` writes its summaries into the block
between :data:`BEGIN` and :data:`END` of a Markdown page.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sim.bench.blocks import writable

#: Issue 16's targets, in milliseconds.
MAX_MS, P99_MS = 2.5, 1.5
#: The markers of the rendered block.
BEGIN, END = "<!-- campaign-tail:begin -->", "<!-- campaign-tail:end -->"


def run_once(scenario: Any, backend: str,
             settings: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run of ``scenario`` on ``backend`` (with these backend ``settings``): the landers'
    step statistics and outcome."""
    from sim.runner import run_scenario

    result = run_scenario(scenario, solver=backend, solver_settings=settings or None)
    landers = [i for i, a in enumerate(result.log.agents)
               if scenario.agents[i].model().role == "lander"]
    out = []
    for i in landers:
        t = np.asarray(result.log.agents[i].timing.agent, dtype=float)[1:]
        out.append({"median": float(np.median(t)), "p99": float(np.percentile(t, 99)),
                    "max": float(np.max(t))})
    s = result.summary
    return {"landers": out, "landed": bool(s["landed"]), "theta_updates": s["theta_updates"],
            "fallback_steps": s["fallback_steps"]}


def candidate(text: str, backends: list[str]) -> tuple[str, str, dict[str, Any]]:
    """``(name, solver, settings)`` of one ``--candidate``; ``ValueError`` with the reason."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"got {text!r}, not JSON ({exc})") from None
    keys = ("name", "solver", "settings")
    if not isinstance(value, dict) or set(value) - set(keys) or "solver" not in value:
        raise ValueError(f"got {text!r}, expected a JSON object with keys among "
                         f"{', '.join(keys)}, the solver given")
    name, solver = str(value.get("name") or text), value["solver"]
    settings = value.get("settings", {})
    if name == "run":
        raise ValueError("name: got 'run', expected another name (each row's run number)")
    if solver not in backends:
        raise ValueError(f"solver: got {solver!r}, expected an installed backend among "
                         f"{', '.join(backends)}")
    if not isinstance(settings, dict):
        raise ValueError(f"settings: got {settings!r}, expected a JSON object")
    return name, solver, settings


def summarize(rows: list[dict[str, Any]], backend: str) -> dict[str, Any]:
    """Medians over the runs, the shares within the targets, the landings."""
    stats = [lander for r in rows for lander in r[backend]["landers"]]
    med = {k: float(np.median([x[k] for x in stats])) for k in ("median", "p99", "max")}
    return {"backend": backend, "landers": len(stats), "median_of": med,
            "worst_of_max": float(np.max([x["max"] for x in stats])),
            "share_max_within": float(np.mean([x["max"] <= MAX_MS for x in stats])),
            "share_p99_within": float(np.mean([x["p99"] <= P99_MS for x in stats])),
            "landed": int(sum(r[backend]["landed"] for r in rows)), "runs": len(rows),
            "fallback_steps": int(sum(r[backend]["fallback_steps"] for r in rows))}


def render(record: dict[str, Any], source: str = "docs/results/campaign-tail.json") -> str:
    """The saved record's Markdown: the command, then per backend the medians over the runs,
    the ratio of its median to the first backend's, the shares within the targets and the
    landings."""
    summaries = record["summaries"]
    first = summaries[0]
    load = record.get("load_average")
    load_text = "" if not load else f", load average after the run {load[0]:.2f}"
    lines = [f"`{record['command']}` (seed {record['seed']}: {first['runs']} of the "
             f"{record['drawn']} drawn runs have a wind and no fault; BLAS and OpenMP pinned to "
             f"one thread{load_text}; saved in `{source}`). Medians over the runs of the "
             "lander's median / p99 / max step:", ""]
    for sm in summaries:
        m = sm["median_of"]
        ratio = m["median"] / first["median_of"]["median"]
        lines.append(
            f"* `{sm['backend']}`: {m['median']:.3f} / {m['p99']:.2f} / {m['max']:.2f} ms "
            f"(median {ratio:.2f}x `{first['backend']}`'s); max <= {MAX_MS} ms in "
            f"{100 * sm['share_max_within']:.0f} % of the runs, p99 <= {P99_MS} ms in "
            f"{100 * sm['share_p99_within']:.0f} %; worst single step "
            f"{sm['worst_of_max']:.2f} ms; landed {sm['landed']} of {sm['runs']}, "
            f"{sm['fallback_steps']} fallback steps.")
    return "\n".join(lines) + "\n"


def _load() -> list[float] | None:
    try:
        import os

        return list(os.getloadavg())
    except (AttributeError, OSError):
        return None


def _fail(message: str) -> int:
    print(f"python -m benchmarks.campaign_tail: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Draw, run, print (and save) the comparison."""
    from ltv_mpc import available_backends
    from ltv_mpc.errors import LtvMpcError
    from ltv_mpc.solvers.registry import make_backend
    from sim.bench.threads import pinned_threads
    from sim.campaign import CampaignConfig
    from sim.campaign.core import draw_scenario

    p = argparse.ArgumentParser(prog="python -m benchmarks.campaign_tail", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", type=int, default=100,
                   help="campaign runs to draw (default 100); those with a wind and no fault "
                        "are run")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--backends", default="osqp,ipm,osqp_ipm",
                   help="comma-separated (default osqp,ipm,osqp_ipm)")
    p.add_argument("--candidate", action="append", default=[], metavar="JSON",
                   help='a backend with settings: {"name": ..., "solver": ..., "settings": '
                        '{...}} (repeatable)')
    p.add_argument("--json", type=Path, help="save the rows and the summaries here")
    p.add_argument("--render", nargs=2, type=Path, metavar=("JSON", "PAGE"),
                   help="render a saved JSON into the page's marked block and stop")
    args = p.parse_args(argv)
    if args.render:
        from sim.bench.blocks import render_block

        source = str(args.render[0])
        problem = render_block(args.render[0], args.render[1], BEGIN, END,
                               lambda record: render(record, source))
        return 0 if problem is None else _fail(f"--render: {problem}")
    if args.runs < 1:
        return _fail(f"--runs: got {args.runs}, expected an integer >= 1")
    if args.seed < 0:
        return _fail(f"--seed: got {args.seed}, expected an integer >= 0")
    backends = list(dict.fromkeys(b for b in args.backends.split(",") if b))
    unknown = [b for b in backends if b not in available_backends()]
    if unknown or not backends:
        return _fail(f"--backends: got {args.backends!r}, expected installed backends among "
                     f"{', '.join(available_backends())}")
    runs: list[tuple[str, str, dict[str, Any]]] = [(b, b, {}) for b in backends]
    for text in args.candidate:
        try:
            runs.append(candidate(text, list(available_backends())))
            make_backend(runs[-1][1], runs[-1][2])  # the backend's own checks, before any run
        except (ValueError, LtvMpcError) as exc:
            return _fail(f"--candidate: {exc}")
    names = [r[0] for r in runs]
    if len(set(names)) < len(names):
        return _fail(f"--candidate: got the names {names}, expected each name once")
    problem = None if args.json is None else writable(args.json)
    if problem is not None:
        return _fail(f"--json: {problem}")
    config = CampaignConfig(runs=args.runs, seed=args.seed)
    kept = [(k, s) for k in range(args.runs)
            if (s := draw_scenario(config, k)).winds and s.faults is None]
    if not kept:
        return _fail(f"--runs: none of the {args.runs} drawn runs has a wind and no fault, "
                     "expected more runs")
    rows: list[dict[str, Any]] = []
    try:
        with pinned_threads(1):
            for _, scenario in kept[:1]:  # compile and fill the caches before any timing
                for _, b, settings in runs:
                    run_once(scenario, b, settings)
            for j, (k, scenario) in enumerate(kept):
                order = runs if j % 2 == 0 else runs[::-1]
                rows.append({"run": k, **{name: run_once(scenario, b, settings)
                                          for name, b, settings in order}})
    except LtvMpcError as exc:  # a setting OSQP rejects shows at the first set-up
        return _fail(f"--candidate: {exc}")
    summaries = [summarize(rows, name) for name in names]
    for sm in summaries:
        m = sm["median_of"]
        print(f"{sm['backend']:10s} {sm['runs']} runs ({sm['landers']} landers): medians over "
              f"the runs of the lander's median / p99 / max step {m['median']:.3f} / "
              f"{m['p99']:.2f} / {m['max']:.2f} ms; worst {sm['worst_of_max']:.2f} ms; "
              f"max <= {MAX_MS} ms in {100 * sm['share_max_within']:.0f} %, p99 <= {P99_MS} ms "
              f"in {100 * sm['share_p99_within']:.0f} % of the runs; landed {sm['landed']}/"
              f"{sm['runs']}, {sm['fallback_steps']} fallback steps")
    if args.json is not None:
        command = "python -m benchmarks.campaign_tail " + " ".join(
            ["--runs", str(args.runs), "--seed", str(args.seed), "--backends",
             ",".join(backends)] + [f"--candidate {shlex.quote(text)}" for text in args.candidate])
        args.json.write_text(json.dumps({"command": command, "seed": args.seed,
                                         "drawn": args.runs, "load_average": _load(),
                                         "summaries": summaries, "rows": rows}, indent=1)
                             + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
