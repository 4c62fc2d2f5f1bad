"""The descent guard's hard cases: touchdown after rendezvous, on the platform.

``python -m benchmarks.guard_cases [--json FILE]`` runs:

* ``wind-boat``: the built-in (a gust on the boat, guarded);
* ``far start``: ``nominal-guarded`` with the quadcopter at [12, -8, 6] and the boat at [-6, 5];
* ``far start, parallel, clarabel``: the same with ``mode = "parallel"`` on Clarabel;

and prints per case the rendezvous and touchdown times, the lander's outcome, its distance to
the pad (``pad_offset_xy``), its sink rate at touchdown and its lowest height above the water
while outside the capture radius.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any

from sim.bench.blocks import writable


def cases() -> dict[str, Any]:
    """The three scenarios, by name."""
    from sim.scenario import builtin

    guarded = builtin("nominal-guarded")
    quad, boat = guarded.agents
    agents = (dataclasses.replace(quad, position=(12.0, -8.0, 6.0)),
              dataclasses.replace(boat, position=(-6.0, 5.0, 0.0)))
    far = dataclasses.replace(guarded, agents=agents)
    return {"wind-boat": builtin("wind-boat"), "far start": far,
            "far start, parallel, clarabel": dataclasses.replace(far, mode="parallel",
                                                                 solver="clarabel")}


def main(argv: list[str] | None = None) -> int:
    """Run the cases; one line each."""
    from sim.runner import run_scenario

    p = argparse.ArgumentParser(prog="python -m benchmarks.guard_cases", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", type=Path, help="save the rows here")
    args = p.parse_args(argv)
    problem = None if args.json is None else writable(args.json)
    if problem is not None:
        print(f"python -m benchmarks.guard_cases: --json: {problem}", file=sys.stderr)
        return 2
    rows = []
    for name, scenario in cases().items():
        s = run_scenario(scenario).summary
        lander = s["landers"][0]
        row = {"case": name, "rendezvous_time": s["rendezvous_time"],
               "touchdown_time": lander["touchdown_time"], "outcome": lander["outcome"],
               "reason": lander["reason"],
               "pad_offset_xy": lander["pad_offset_xy"],
               "touchdown_speed": lander["touchdown_speed"],
               "min_height_outside_capture_m": lander["min_height_outside_capture_m"],
               "theta_updates": s["theta_updates"],
               "constraint_excess_max": s.get("constraint_excess_max")}
        rows.append(row)
        print(json.dumps(row), flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
