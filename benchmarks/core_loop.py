"""Timing of one agent's real-time loop (issue "core engine"): every backend, in one run.

Runs the quadcopter from rest at [4, 2, 5] to theta = [-0.67, -0.33, 0] (and the boat from
[-3, -1.5]) for ``--steps`` samples on the nonlinear plant (RK4 substeps), once per backend,
and prints median and p99 of the per-step time split into linearize / assemble / solve. The
``osqp_fresh`` backend sets OSQP up afresh at every step: the naive path, the in-run reference.
The first (cold-start) step is excluded from the statistics and reported apart.

Usage::

    python -m benchmarks.core_loop [--steps 150] [--backends osqp,osqp_fresh,clarabel,...]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from ltv_mpc import MPC, Boat, Quadcopter, available_backends
from ltv_mpc.discretize import rollout

WEIGHTS = {"quadcopter": ([30, 30, 6, 1, 1, 1, 1, 1, 1], [1, 1, 1, 1]),
           "boat": ([5, 5, 1, 1, 1, 1], [1, 1, 1])}
STARTS = {"quadcopter": [4.0, 2.0, 5.0], "boat": [-3.0, -1.5]}
THETA = np.array([-0.67, -0.33, 0.0])


def run_loop(model: Any, backend: str, steps: int) -> dict[str, Any]:
    """Closed loop of one agent; per-step phase times (ms), iterations and the landing error."""
    Q, R = WEIGHTS[model.kind]
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=backend)
    x = np.zeros(model.nx)
    start = STARTS[model.kind]
    x[: len(start)] = start
    rows = []
    for _ in range(steps):
        plan = mpc.solve(x, THETA)
        t = plan.timing
        rows.append((t["linearize"], t["assemble"], t["solve"],
                     t["linearize"] + t["assemble"] + t["solve"], plan.iterations,
                     plan.fallback))
        x = rollout(model, x, np.tile(plan.first_input, (10, 1)), 0.01)[-1]
    arr = np.array(rows[1:], dtype=float)
    stats = {name: {"median": float(np.median(arr[:, i])),
                    "p99": float(np.percentile(arr[:, i], 99))}
             for i, name in enumerate(("linearize", "assemble", "solve", "step"))}
    return {"agent": model.kind, "backend": backend, "cold_start_ms": rows[0][3],
            **stats, "iterations_median": float(np.median(arr[:, 4])),
            "fallbacks": int(arr[:, 5].sum()),
            "final_error_m": float(np.linalg.norm(model.C @ x - model.C @ model.H_x @ THETA))}


def main(argv: list[str] | None = None) -> int:
    """Run every requested backend for both agents and print a table (and JSON with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=150)
    parser.add_argument("--backends", default=",".join(
        b for b in available_backends() if b not in ("osqp_qpsolvers",)))
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    records = []
    for model in (Quadcopter(), Boat()):
        for backend in args.backends.split(","):
            records.append(run_loop(model, backend, args.steps))
            r = records[-1]
            print(f"{r['agent']:10s} {r['backend']:14s} step {r['step']['median']:7.3f} ms "
                  f"(p99 {r['step']['p99']:7.3f})  lin {r['linearize']['median']:.3f}  "
                  f"asm {r['assemble']['median']:.3f}  solve {r['solve']['median']:.3f}  "
                  f"iters {r['iterations_median']:.0f}  fallbacks {r['fallbacks']}  "
                  f"error {r['final_error_m']:.1e} m", flush=True)
    by = {(r["agent"], r["backend"]): r for r in records}
    if ("quadcopter", "osqp") in by and ("quadcopter", "osqp_fresh") in by:
        ratio = (by["quadcopter", "osqp_fresh"]["step"]["median"]
                 / by["quadcopter", "osqp"]["step"]["median"])
        print(f"osqp warm vs set-up-every-step (quadcopter): {ratio:.2f}x faster")
    if ("boat", "osqp") in by and ("quadcopter", "osqp") in by:
        ratio = by["boat", "osqp"]["step"]["median"] / by["quadcopter", "osqp"]["step"]["median"]
        print(f"boat step / quadcopter step (osqp): {ratio:.2f}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(records, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
