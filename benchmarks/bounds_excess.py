"""The largest ``constraint_excess`` over every undisturbed built-in scenario and backend.

``python benchmarks/bounds_excess.py [--backends osqp,clarabel,...] [--json FILE]`` runs each
built-in scenario without winds or gusts (``nominal``, ``nominal-guarded``, ``fleet``,
``pairs``, ``solo``) on every installed backend (or those given), and prints per run the
largest excess of any state or input bound on the plant (``summary.json``'s
``constraint_excess_max``, in the bound's unit) and which bound it was, then the largest of all.
The target is at most 1e-5 everywhere.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    """Run the grid; print one line per run and the overall maximum."""
    from ltv_mpc import available_backends
    from sim.runner import run_scenario
    from sim.scenario import builtin, builtin_names

    p = argparse.ArgumentParser(prog="python benchmarks/bounds_excess.py", description=__doc__)
    p.add_argument("--backends", help="comma-separated (default: every installed backend)")
    p.add_argument("--json", type=Path, help="save the rows here")
    args = p.parse_args(argv)
    backends = args.backends.split(",") if args.backends else list(available_backends())
    names = [n for n in builtin_names() if not builtin(n).winds and not builtin(n).gusts]
    rows = []
    for name in names:
        for backend in backends:
            s = run_scenario(builtin(name), solver=backend).summary
            worst, where = 0.0, None
            for agent in s["agents"]:
                for bound, value in (agent.get("constraint_excess") or {}).items():
                    if value > worst:
                        worst, where = value, f"{agent.get('name', agent['kind'])}.{bound}"
            rows.append({"scenario": name, "backend": backend, "landed": s["landed"],
                         "constraint_excess_max": s.get("constraint_excess_max"),
                         "worst": worst, "where": where, "fallback_steps": s["fallback_steps"]})
            print(f"{name:16s} {backend:16s} landed={s['landed']!s:5s} "
                  f"excess={worst:.3g} ({where}) fallbacks={s['fallback_steps']}", flush=True)
    top = max(rows, key=lambda r: r["worst"])
    print(f"largest constraint_excess over {len(rows)} runs: {top['worst']:.3g} "
          f"({top['scenario']}, {top['backend']}, {top['where']})")
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
