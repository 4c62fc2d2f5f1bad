"""Results pages from saved JSON: `make docs-results`.

``python tools/docs_results.py run``  runs the paper's scenarios (osqp) and saves each summary as
``docs/results/<case>.json``; ``python tools/docs_results.py render`` (also run by ``run``) writes
the README's results block and ``docs/results.md`` from those files only. No figure on these
pages is typed by hand: change the code, re-run, and the pages follow. A test checks that the
README block is what ``render`` makes of the saved JSON.
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results"
BEGIN = "<!-- results:begin"
END = "<!-- results:end -->"

#: (file stem, built-in scenario, overrides of the scenario, what the paper reports)
CASES: tuple[tuple[str, str, dict[str, Any], str], ...] = (
    ("nominal", "nominal", {}, "lands; four θ updates early on (Fig. 2)"),
    ("wind", "wind", {}, "lands; small θ updates thanks to the terminal constraints (Fig. 4)"),
    ("wind-capped", "wind", {"alpha_policy": "capped"},
     "with terminal constraints: fewer, smaller updates than without"),
    ("wind-no-terminal", "wind-no-terminal", {},
     "lands; bigger θ changes, the boat moves towards the quadcopter (Fig. 5)"),
    ("nominal-guarded", "nominal-guarded", {}, "(ours) nominal with the descent guard"),
    ("wind-boat", "wind-boat", {}, "(ours) a 1.5 m/s² gust on the boat, guarded landing"),
)

#: The fleet scenarios (docs/results.md only): (file stem, built-in scenario).
FLEET_CASES: tuple[tuple[str, str], ...] = (("fleet", "fleet"), ("pairs", "pairs"),
                                            ("solo", "solo"))


#: Why our runs differ from the paper's figures: words that stay true while the numbers move.
WHY = (
    "Why they differ from the paper:",
    "",
    "* **Nominal.** Our cold start at t0 is solved to convergence (Clarabel, exact cone), so its "
    "planned terminal output is already within the trigger threshold of θ(t0) and the trigger "
    "need not fire; the paper's early updates are consistent with an inexact t0 solve.",
    "* **Wind, literal Lemma 2.** Each η-step of θ grows α by the rule of Lemma 2, which after a "
    "few updates exceeds ᾱ several times over: the terminal set then hardly binds, and the counts "
    "with and without terminal constraints come out close.",
    "* **Wind, `alpha_policy = \"capped\"`.** With α capped at ᾱ the terminal set keeps binding "
    "and the paper's observation appears: fewer θ updates with terminal constraints than without.",
    "* The hard terminal constraint is out of reach for the first steps (5 m up, a 3 s horizon); "
    "the exact-penalty slack keeps every QP solved and the plans report the miss "
    "([design.md](design.md)).",
)


def run_cases() -> None:
    """Run every case and save its summary under docs/results/."""
    from sim.runner import run_scenario
    from sim.scenario import load_scenario

    RESULTS.mkdir(parents=True, exist_ok=True)
    for stem, name, overrides, _ in (*CASES, *((f, n, {}, "") for f, n in FLEET_CASES)):
        scenario = replace(load_scenario(name), **overrides)
        summary = run_scenario(scenario, solver="osqp").summary  # the reproduction's solver
        path = RESULTS / f"{stem}.json"
        path.write_text(json.dumps(summary, indent=2, default=str) + "\n", encoding="utf-8")
        print(path, file=sys.stderr)


def _load(stem: str) -> dict[str, Any] | None:
    path = RESULTS / f"{stem}.json"
    return json.loads(path.read_text(encoding="utf-8")) if path.exists() else None


def _seconds(value: Any, missing: str) -> str:
    return missing if value is None else f"{value:.1f} s"


def _offset(s: dict[str, Any]) -> str:
    if not s.get("touchdown"):
        return "did not touch down"
    where = "on the platform" if s.get("landed") else "off the platform"
    return f"{100 * s['landing_offset_xy']:.1f} cm, {where}"


def scenario_table() -> str:
    """The paper's scenarios, ours beside what the paper reports (markdown)."""
    rows = ["| case | θ updates | messages (periodic) | rendezvous | touchdown | landing offset "
            "| the paper |", "|---|---|---|---|---|---|---|"]
    for stem, name, overrides, paper in CASES:
        s = _load(stem)
        if s is None:
            continue
        label = name + "".join(f", {k} = {v}" for k, v in overrides.items())
        rows.append(f"| `{label}` | {s['theta_updates']} | {s['messages_sent']} "
                    f"({s['messages_periodic']}) | {_seconds(s['rendezvous_time'], 'none')} | "
                    f"{_seconds(s['touchdown_time'], 'none')} | {_offset(s)} | {paper} |")
    return "\n".join(rows)


def fleet_table() -> str:
    """The fleet scenarios: one row per lander (markdown)."""
    rows = ["| scenario | lander | group | outcome | group's rendezvous | touchdown | sink rate "
            "| distance to its pad | group's θ updates |", "|---|---|---|---|---|---|---|---|---|"]
    for stem, _ in FLEET_CASES:
        s = _load(stem)
        if s is None or "groups" not in s:
            continue
        groups = {g["name"]: g for g in s["groups"]}
        for r in s["landers"]:
            g = groups[r["group"]]
            offset = ("none" if r["pad_offset_xy"] is None
                      else f"{100 * r['pad_offset_xy']:.1f} cm")
            sink = "none" if r["touchdown_speed"] is None else f"{r['touchdown_speed']:.2f} m/s"
            rows.append(f"| `{stem}` | {r['name']} | {r['group']} | {r['outcome']} | "
                        f"{_seconds(g['rendezvous_time'], 'none')} | "
                        f"{_seconds(r['touchdown_time'], 'none')} | {sink} | {offset} | "
                        f"{g['theta_updates']} |")
    return "\n".join(rows)


def _solvers() -> str:
    """The backends of the saved runs (their summaries' ``solver``)."""
    saved = (_load(stem) for stem, *_ in CASES)
    return ", ".join(sorted({str(s["solver"]) for s in saved if s is not None})) or "none saved"


def readme_block() -> str:
    """The README's results block (between the markers)."""
    return ("Our runs of the paper's scenarios (`make docs-results`: `ltv-mpc simulate NAME "
            f"--solver {_solvers()}`, the reproduction's solver; saved in `docs/results/`), "
            "beside what the paper reports:\n\n"
            + scenario_table()
            + "\n\nWhy they differ, the step times and the benchmark ratios: "
            "[docs/results.md](docs/results.md), [docs/benchmark.md](docs/benchmark.md).\n")


def render() -> None:
    """Write the README block and docs/results.md from the saved JSON."""
    readme = ROOT / "README.md"
    text = readme.read_text(encoding="utf-8")
    head, rest = text.split(BEGIN, 1)
    marker_line, rest = rest.split("\n", 1)
    _, tail = rest.split(END, 1)
    readme.write_text(f"{head}{BEGIN}{marker_line}\n{readme_block()}{END}{tail}",
                      encoding="utf-8")
    page = ["# Results of the paper's scenarios", "",
            "Generated by `make docs-results` from `docs/results/*.json` (one `summary.json` per "
            "case); do not edit.", "", scenario_table(), "", *WHY, "",
            "Step times (both agents' MPC steps, ms) as recorded in the same runs:", "",
            "| case | median | p99 | max |", "|---|---|---|---|"]
    for stem, *_ in CASES:
        s = _load(stem)
        if s is None:
            continue
        ms = s.get("step_ms", {})
        page.append(f"| {stem} | {ms.get('median', float('nan')):.2f} | "
                    f"{ms.get('p99', float('nan')):.2f} | {ms.get('max', float('nan')):.2f} |")
    page += ["", "Timings are of one run on the machine that ran `make docs-results`; compare "
             "ratios measured in one run ([benchmark.md](benchmark.md)), not these absolute "
             "times."]
    page += ["", "## Fleets", "", "The built-in fleet scenarios ([fleets.md](fleets.md)), one row "
             "per lander:", "", fleet_table()]
    (ROOT / "docs" / "results.md").write_text("\n".join(page) + "\n", encoding="utf-8")


def main(argv: list[str]) -> int:
    """``run`` (run the cases, then render) or ``render`` (from saved JSON only)."""
    if argv[:1] not in (["run"], ["render"]):
        print("usage: docs_results.py run|render", file=sys.stderr)
        return 2
    if argv[0] == "run":
        run_cases()
    render()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
