"""The tail of the step times: how many steps exceed a threshold, and where they are.

A real-time loop budgets for its worst step, so each benchmark record carries, besides the
median, ``p99`` and ``max``, the steps slower than :data:`TAIL_MS` and what was happening at
them. The flags come from the run's step records:

``negotiating``
    The step belongs to the theta negotiation (``StepInfo.negotiating``).
``theta_moved``
    The theta of this step's OCP differs from the previous step's, or the agent moved theta at
    this step (``AgentReport.theta``, ``AgentReport.updated``).
``cuts_resolved``
    The MPC re-solved its QP for cutting planes (``Plan.terminal.resolves > 0``).

A step can carry several flags; ``none_of_these`` counts the slow steps with none.

``python -m sim.bench.tail CANDIDATE...`` compares configurations side by side on one scenario
(see :data:`USAGE` and :func:`main`).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Threshold of the tail, in milliseconds.
TAIL_MS = 1.0
TAIL_FLAGS = ("negotiating", "theta_moved", "cuts_resolved")


def tail_summary(step_ms: ArrayLike, flags: Mapping[str, ArrayLike] | None = None, *,
                 steps: ArrayLike | None = None, threshold_ms: float = TAIL_MS,
                 ) -> dict[str, Any]:
    """Count the steps slower than ``threshold_ms`` and classify them by ``flags``.

    Parameters
    ----------
    step_ms
        Step times, in milliseconds, shape (K,) (repeats may be pooled).
    flags
        Boolean arrays of shape (K,), by name (see :data:`TAIL_FLAGS`); none for a controller
        without them (a baseline).
    steps
        Sampling index ``k`` of each entry, shape (K,); default ``0 .. K - 1``.
    threshold_ms
        The threshold, in milliseconds (strictly slower steps count).

    Returns
    -------
    dict
        ``threshold_ms``, ``steps_above`` (count), ``of_steps`` (K), ``where`` (slow steps per
        flag, plus ``none_of_these``) and ``k`` (the sorted distinct indices of slow steps).
    """
    v = np.asarray(step_ms, dtype=float).ravel()
    k = np.arange(v.size) if steps is None else np.asarray(steps, dtype=int).ravel()
    if k.shape != v.shape:
        raise ValueError(f"steps: got shape {k.shape}, expected {v.shape}")
    slow = v > threshold_ms
    flagged = np.zeros(v.size, dtype=bool)
    where: dict[str, int] = {}
    for name, values in (flags or {}).items():
        f = np.asarray(values, dtype=bool).ravel()
        if f.shape != v.shape:
            raise ValueError(f"flags[{name!r}]: got shape {f.shape}, expected {v.shape}")
        where[name] = int(np.sum(slow & f))
        flagged |= f
    where["none_of_these"] = int(np.sum(slow & ~flagged))
    return {"threshold_ms": float(threshold_ms), "steps_above": int(np.sum(slow)),
            "of_steps": int(v.size), "where": where,
            "k": sorted({int(i) for i in k[slow]})}


def pooled_tail(step_ms: Sequence[ArrayLike], flags: Sequence[Mapping[str, ArrayLike]] | None,
                *, skip_first: bool = True, threshold_ms: float = TAIL_MS) -> dict[str, Any]:
    """:func:`tail_summary` of several repeats of a loop, each one's first step left out.

    Parameters
    ----------
    step_ms
        Per repeat, the step times in milliseconds, shape (K_r,).
    flags
        Per repeat, the flags of :func:`tail_summary` (shape (K_r,) each), or None.
    skip_first
        Leave out each repeat's first step (the cold start, as the step statistics do).
    """
    start = 1 if skip_first else 0
    times = [np.asarray(t, dtype=float).ravel() for t in step_ms]
    k = np.concatenate([np.arange(start, t.size) for t in times]) if times else np.zeros(0)
    v = np.concatenate([t[start:] for t in times]) if times else np.zeros(0)
    pooled: dict[str, np.ndarray] | None = None
    if flags:
        names = list(flags[0])
        pooled = {n: np.concatenate([np.asarray(f[n], dtype=bool).ravel()[start:]
                                     for f in flags]) for n in names}
    return tail_summary(v, pooled, steps=k, threshold_ms=threshold_ms)


# -- side by side: ``python -m sim.bench.tail`` ---------------------------------------------------
USAGE = """Side by side on one scenario: the tail of one agent's steps under candidate
configurations, the candidates interleaved (each round runs every candidate once, the order
rotating) with BLAS and OpenMP pinned to one thread.

A candidate is a JSON object with optional keys "name", "settings" (backend settings over the
vehicle's, e.g. {"eps_rel": 1e-2}), "options" (MPCOptions fields, e.g.
{"max_cut_resolves": 1}), "solver" (a backend name, e.g. "osqp_ipm") and "terminal" ("ellipsoid",
"polytope"), applied to the agent's controller only; '{}' is the scenario's configuration.
Per candidate: the agent's step (ms) pooled over the rounds after each run's first step
(median, p99, max, and the range of the rounds' maxima), the same statistics of the per-step
minima over the rounds when every round made the same iterations, its QP iterations (sum, max), the
steps above the threshold and what they were doing, and the outcome (landed, theta updates,
rendezvous and touchdown times, landing offset, fallbacks)."""


@contextlib.contextmanager
def _options_for(kind: str, options: Mapping[str, Any],
                 controller: Mapping[str, str] | None = None) -> Iterator[None]:
    """Give the MPC of every ``kind`` agent these :class:`ltv_mpc.MPCOptions` fields and the
    ``controller`` arguments (``solver``, ``terminal``) (the simulator's controller factory
    wrapped for the duration; nothing else changes)."""
    import sim.runner as runner

    if not options and not controller:
        yield
        return
    build = runner.build_controller

    def with_options(model: Any, **kwargs: Any) -> Any:
        if model.kind == kind:
            if options:
                kwargs["options"] = {**(kwargs.get("options") or {}), **options}
            kwargs.update(controller or {})
        return build(model, **kwargs)

    runner.build_controller = with_options
    try:
        yield
    finally:
        runner.build_controller = build


def _candidate(text: str, index: int) -> dict[str, Any]:
    """One candidate of the command line (see :data:`USAGE`); ``ConfigError`` when bad."""
    from ltv_mpc.errors import ConfigError

    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"candidate {index}: not JSON ({exc})") from None
    keys = {"name", "settings", "options", "solver", "terminal"}
    if not isinstance(value, dict):
        raise ConfigError(f"candidate {index}: got {text!r}, expected a JSON object with keys "
                          f"among {', '.join(sorted(keys))}")
    unknown = sorted(set(value) - keys)
    if unknown:
        raise ConfigError(f"candidate {index}: got key {unknown[0]!r}, expected one of "
                          f"{', '.join(sorted(keys))}")
    controller = {k: value[k] for k in ("solver", "terminal") if k in value}
    for key, given in controller.items():
        if not isinstance(given, str):
            raise ConfigError(f"candidate {index}: {key} must be a string, got {given!r}")
    for key in ("settings", "options"):
        if not isinstance(value.get(key) or {}, dict):
            raise ConfigError(f"candidate {index}: {key} must be a JSON object, "
                              f"got {value[key]!r}")
    return {"name": str(value.get("name") or text), "settings": dict(value.get("settings") or {}),
            "options": dict(value.get("options") or {}), "controller": controller}


def side_by_side(scenario: Any, kind: str, candidates: Sequence[Mapping[str, Any]],
                 rounds: int, threshold_ms: float = TAIL_MS) -> list[dict[str, Any]]:
    """One record per candidate (see :data:`USAGE`), the runs interleaved over ``rounds``."""
    from sim.bench.bench import StepFlags
    from sim.runner import run_scenario

    index = [a.kind for a in scenario.agents].index(kind)
    runs: list[list[tuple[Any, StepFlags]]] = [[] for _ in candidates]
    for r in range(rounds):
        for j in [(r + c) % len(candidates) for c in range(len(candidates))]:
            cand, flags = candidates[j], StepFlags()
            with _options_for(kind, cand["options"], cand.get("controller")):
                result = run_scenario(scenario, on_step=flags,
                                      settings_by_kind={kind: cand["settings"]})
            runs[j].append((result, flags))
    return [_side_record(cand, got, index, threshold_ms)
            for cand, got in zip(candidates, runs, strict=True)]


def _side_record(cand: Mapping[str, Any], got: list[tuple[Any, Any]], index: int,
                 threshold_ms: float) -> dict[str, Any]:
    traces = [result.log.agent(index) for result, _ in got]
    steps = [np.asarray(tr.timing.agent, dtype=float) for tr in traces]
    rest = np.concatenate([t[1:] for t in steps])
    iters = np.asarray(traces[0].iterations)[1:]
    summary = got[0][0].summary
    row = summary["agents"][index]
    same = all(np.array_equal(tr.iterations, traces[0].iterations) for tr in traces)
    # the same iterations at every step of every round: the per-step minimum over the rounds
    # keeps each step's compute and drops the machine's interruptions
    fastest = (np.min(np.stack([t[1:] for t in steps]), axis=0)
               if same and len({t.size for t in steps}) == 1 else None)
    return {
        "name": cand["name"], "settings": dict(cand["settings"]),
        "options": dict(cand["options"]), "controller": dict(cand.get("controller") or {}),
        "rounds": len(got),
        "step_ms": {"median": float(np.median(rest)), "p99": float(np.percentile(rest, 99)),
                    "max": float(np.max(rest)),
                    "round_max": [float(np.max(t[1:])) for t in steps]},
        "step_ms_min_of_rounds": None if fastest is None else {
            "median": float(np.median(fastest)), "p99": float(np.percentile(fastest, 99)),
            "max": float(np.max(fastest))},
        "iterations": {"sum": int(np.sum(iters)), "max": int(np.max(iters)),
                       "median": float(np.median(iters)), "same_every_round": same},
        "tail": pooled_tail(steps, [flags.agent(index) for _, flags in got],
                            threshold_ms=threshold_ms),
        "landed": [bool(result.summary["landed"]) for result, _ in got],
        "theta_updates": row["theta_updates"], "rendezvous_time": summary["rendezvous_time"],
        "touchdown_time": summary["touchdown_time"],
        "landing_offset_xy": summary["landing_offset_xy"],
        "fallback_steps": row["fallback_steps"],
        "max_constraint_violation": summary["max_constraint_violation"],
    }


def _table(records: Sequence[Mapping[str, Any]]) -> str:
    lines = ["| candidate | median / p99 / max step (ms) | per-step minima over the rounds "
             "(ms) | round maxima (ms) | iterations sum (max) | steps > 1 ms | landed, theta "
             "updates, rendezvous / touchdown (s), offset (m), fallbacks |",
             "|---|---|---|---|---|---|---|"]
    for r in records:
        s, it, m = r["step_ms"], r["iterations"], r["step_ms_min_of_rounds"]
        fastest = "-" if m is None else f"{m['median']:.3f} / {m['p99']:.2f} / {m['max']:.2f}"
        lines.append(
            f"| {r['name']} | {s['median']:.3f} / {s['p99']:.2f} / {s['max']:.2f} | {fastest} | "
            f"{min(s['round_max']):.2f}-{max(s['round_max']):.2f} | {it['sum']} ({it['max']}) | "
            f"{r['tail']['steps_above']} of {r['tail']['of_steps']} | "
            f"{'yes' if all(r['landed']) else 'NO'}, {r['theta_updates']}, "
            f"{r['rendezvous_time']} / {r['touchdown_time']}, "
            f"{r['landing_offset_xy']:.4f}, {r['fallback_steps']} |")
    return "\n".join(lines)


def _ratios(records: Sequence[Mapping[str, Any]]) -> str:
    """Each candidate's median, p99 and max step over the first candidate's, measured beside it
    (pooled over the rounds, and of the per-step minima where both have them)."""
    first = records[0]

    def over(a: Mapping[str, Any] | None, b: Mapping[str, Any] | None) -> str:
        if a is None or b is None:
            return "-"
        return " / ".join(f"{a[q] / b[q]:.2f}" for q in ("median", "p99", "max"))

    lines = [f"Over the first candidate's (`{first['name']}`), the same rounds:", "",
             "| candidate | median / p99 / max | per-step minima: median / p99 / max |",
             "|---|---|---|"]
    for r in records[1:]:
        lines.append(f"| {r['name']} | {over(r['step_ms'], first['step_ms'])} | "
                     f"{over(r['step_ms_min_of_rounds'], first['step_ms_min_of_rounds'])} |")
    return "\n".join(lines)


#: The markers of the record's block in docs/tuning.md.
BEGIN, END = "<!-- tail:begin -->", "<!-- tail:end -->"


def render(record: Mapping[str, Any], source: str = "docs/results/tail.json") -> str:
    """The saved record's Markdown: the command's table, its scenario and the machine's load;
    ``source`` is where the record is saved."""
    load = record.get("load_average")
    load_text = "" if not load else f", load average after the run {load[0]:.2f}"
    return (f"`{record['command']}` ({record['scenario']}, agent {record['agent']}, "
            f"{record['records'][0]['rounds']} rounds interleaved, BLAS and OpenMP pinned to one "
            f"thread{load_text}; saved in `{source}`):\n\n"
            + _table(record["records"]) + "\n"
            + ("" if len(record["records"]) < 2 else "\n" + _ratios(record["records"]) + "\n"))


def _fail(message: str) -> int:
    print(f"python -m sim.bench.tail: {message}", file=sys.stderr)
    return 2


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim.bench.tail [SCENARIO] [--agent KIND] [--rounds R] [--json FILE] CAND...``
    or ``python -m sim.bench.tail --render JSON PAGE``."""
    from ltv_mpc.errors import LtvMpcError
    from ltv_mpc.models import Quadcopter
    from sim.bench.blocks import render_block, writable
    from sim.bench.threads import pinned_threads
    from sim.scenario import load_scenario

    p = argparse.ArgumentParser(prog="python -m sim.bench.tail", description=USAGE,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("candidates", nargs="*", help="JSON objects (see above)")
    p.add_argument("--scenario", default="wind", help="built-in name or TOML file (wind)")
    p.add_argument("--agent", default=Quadcopter.kind,
                   help=f"the agent kind ({Quadcopter.kind})")
    p.add_argument("--rounds", type=int, default=3, help="runs of each candidate (3)")
    p.add_argument("--json", type=Path, metavar="FILE", help="write the records as JSON")
    p.add_argument("--render", nargs=2, type=Path, metavar=("JSON", "PAGE"),
                   help="render a saved JSON into the page's marked block and stop")
    p.add_argument("--block", default="tail", metavar="NAME",
                   help="with --render: the block between <!-- NAME:begin --> and "
                        "<!-- NAME:end --> (tail)")
    args = p.parse_args(argv)
    if args.render:
        if not args.block.replace("-", "").isalnum():
            return _fail(f"--block: got {args.block!r}, expected letters, digits and dashes")
        source = str(args.render[0])
        begin, end = ((BEGIN, END) if args.block == "tail"
                      else (f"<!-- {args.block}:begin -->", f"<!-- {args.block}:end -->"))
        problem = render_block(args.render[0], args.render[1], begin, end,
                               lambda record: render(record, source))
        return 0 if problem is None else _fail(f"--render: {problem}")
    if not args.candidates:
        return _fail("no candidate: give at least one JSON object ('{}' is the scenario's "
                     "configuration)")
    if args.rounds < 1:
        return _fail(f"--rounds: got {args.rounds}, expected an integer >= 1")
    problem = None if args.json is None else writable(args.json)
    if problem is not None:
        return _fail(f"--json: {problem}")
    try:
        candidates = [_candidate(text, i) for i, text in enumerate(args.candidates)]
        scenario = load_scenario(args.scenario)
        kinds = [a.kind for a in scenario.agents]
        if args.agent not in kinds:
            return _fail(f"--agent: got {args.agent!r}, expected one of the scenario's kinds: "
                         f"{', '.join(dict.fromkeys(kinds))}")
        with pinned_threads(1) as pinning:
            records = side_by_side(scenario, args.agent, candidates, args.rounds)
    except LtvMpcError as exc:  # a bad candidate, scenario, setting or solver: one line
        return _fail(str(exc))
    load = os.getloadavg() if hasattr(os, "getloadavg") else None
    print(_table(records))
    print(f"scenario {scenario.name}, agent {args.agent}, {args.rounds} rounds "
          f"interleaved, threads pinned, load average after {load}")
    if args.json:
        command = "python -m sim.bench.tail " + " ".join(
            [f"--scenario {args.scenario}", f"--agent {args.agent}",
             f"--rounds {args.rounds}"] + [f"'{c}'" for c in args.candidates])
        args.json.write_text(json.dumps({"scenario": scenario.name, "agent": args.agent,
                                         "command": command, "load_average": load,
                                         "pinning": pinning, "records": records},
                                        indent=1, default=str), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
