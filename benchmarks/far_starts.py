"""Bounds in the QP's own plans far from the origin: absolute coordinates against deviations.

A solver's relative tolerance should mean the same 1 km from the origin as next to the target.
This runs undisturbed closed loops on the nonlinear plant (sim.plant.plant_step, RK4 in 10
substeps), each with the QP posed in absolute coordinates and in deviations from the step's
reference (MPCOptions.deviations):

* ``z1000``: the quadcopter from rest at z = 1000 m to theta = 0 (|vz| <= 4 active);
* ``x1000``: the quadcopter from rest at x = 1000 m, z = 5 m;
* ``near``: the quadcopter from rest at [4, 2, 5] (the core loop's start);
* ``omega``: the boat from [4, -5, 1 rad, 1, 0.5, 0.1] to [-2, 2] (|omega| <= 0.5 active).

Per run it records the largest excess of any bound on the plant (``constraint_excess``), the
largest inside the QP's plans (stages 1..N, which the plant never sees), the solver's
iterations (sum and largest step) and the fallback steps. Iterations are deterministic; no
time is measured.

Usage::

    python -m benchmarks.far_starts [--backends osqp,ipm,osqp_ipm,clarabel] [--steps 40]
                                    [--json FILE]
    python -m benchmarks.far_starts --render FILE docs/tuning.md
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.core_loop import WEIGHTS
from ltv_mpc import Boat, Quadcopter
from ltv_mpc.models.base import Model
from ltv_mpc.solvers import SolveStatus
from sim.bench.blocks import render_block, writable

#: The core loop's weights (diagonals of Q and R), by vehicle class.
QUAD_WEIGHTS, BOAT_WEIGHTS = WEIGHTS[Quadcopter.kind], WEIGHTS[Boat.kind]

#: name: (vehicle class, diagonals of Q and R, initial state (padded with zeros), theta)
Weights = tuple[Sequence[float], Sequence[float]]
CASES: dict[str, tuple[type[Model], Weights, list[float], list[float]]] = {
    "z1000": (Quadcopter, QUAD_WEIGHTS, [0.0, 0.0, 1000.0], [0.0, 0.0, 0.0]),
    "x1000": (Quadcopter, QUAD_WEIGHTS, [1000.0, 0.0, 5.0], [0.0, 0.0, 0.0]),
    "near": (Quadcopter, QUAD_WEIGHTS, [4.0, 2.0, 5.0], [0.0, 0.0, 0.0]),
    "omega": (Boat, BOAT_WEIGHTS, [4.0, -5.0, 1.0, 1.0, 0.5, 0.1], [-2.0, 2.0, 0.0]),
}

BEGIN, END = "<!-- far-starts:begin -->", "<!-- far-starts:end -->"


def run_case(case: str, backend: str, deviations: bool, steps: int) -> dict[str, Any]:
    """One closed loop and its figures.

    Parameters
    ----------
    case
        A key of :data:`CASES`.
    backend
        The solver backend's name (``osqp``, ``clarabel``, ...).
    deviations
        ``MPCOptions.deviations``: the QP in deviations from the step's reference.
    steps
        Closed-loop steps (of 0.1 s).

    Returns
    -------
    dict
        ``plant_excess`` and ``plan_excess`` (the largest excess of any bound, in its unit, on
        the plant and inside the plans' stages 1..N), ``plan_excess_by_bound`` (the bounds the
        plans exceed and by how much), ``iterations_sum``, ``iterations_max`` (the solver's,
        per step), ``not_solved_steps`` (steps whose status is not ``solved``: inaccurate, at
        the iteration limit, or a fallback) and ``fallback_steps``, with the arguments.
    """
    from ltv_mpc import MPC
    from sim.plant import plant_step
    from sim.runner import constraint_excess

    vehicle, (Q, R), start, theta = CASES[case]
    model = vehicle()
    mpc = MPC(model, horizon=3.0, dt=0.1, Q=np.diag(Q), R=np.diag(R), solver=backend,
              options={"deviations": deviations})
    x = np.zeros(model.nx)
    x[: len(start)] = start
    X, U, iterations, fallbacks, inaccurate = [x], [], [], 0, 0
    plan_worst: dict[str, float] = {}
    for k in range(steps):
        plan = mpc.solve(x, theta)
        excess = constraint_excess(model, np.asarray(plan.states)[1:], np.asarray(plan.inputs))
        for bound, value in excess.items():
            plan_worst[bound] = max(plan_worst.get(bound, 0.0), value)
        iterations.append(plan.iterations)
        fallbacks += bool(plan.fallback)
        inaccurate += plan.status is not SolveStatus.SOLVED
        x = plant_step(model, x, plan.first_input, 0.1 * k, 0.1)
        X.append(x)
        U.append(plan.first_input)
    plant = constraint_excess(model, np.array(X), np.array(U))
    worst = max(plan_worst, key=lambda b: plan_worst[b])
    return {"case": case, "backend": backend, "deviations": deviations, "steps": steps,
            "plant_excess": max(plant.values()), "plan_excess": plan_worst[worst],
            "plan_excess_by_bound": {b: v for b, v in plan_worst.items() if v > 0.0},
            "not_solved_steps": inaccurate,
            "iterations_sum": int(sum(iterations)), "iterations_max": int(max(iterations)),
            "fallback_steps": fallbacks}


def render(rows: list[dict[str, Any]]) -> str:
    """The markdown table of the rows (absolute and deviations side by side)."""
    def cell(r: dict[str, Any]) -> str:
        by_bound = r.get("plan_excess_by_bound") or {}
        top = sorted(by_bound, key=lambda b: -by_bound[b])[:2]
        where = f" ({', '.join(f'{b} {by_bound[b]:.2g}' for b in top)})" if top else ""
        notes = [f"{label}: {r[key]}" for key, label in
                 (("not_solved_steps", "not solved"), ("fallback_steps", "fallbacks"))
                 if r.get(key)]
        return (f"{r['plant_excess']:.2g} / {r['plan_excess']:.2g}{where} / "
                f"{r['iterations_sum']} ({r['iterations_max']})"
                + (f"; {', '.join(notes)}" if notes else ""))

    if not isinstance(rows, list) or not rows:
        raise ValueError("expected a non-empty list of runs")
    by_key = {(r["case"], r["backend"], r["deviations"]): r for r in rows}
    lines = ["",
             "Generated by `make far-starts` from `docs/results/far-starts.json`. Each cell: "
             "excess on the plant / in the plans (the two bounds the plans exceed most) / "
             "iterations summed (largest step); then the steps whose QP was not `solved` "
             "(inaccurate or at the iteration limit) and the fallback steps, if any.", "",
             "| case | backend | absolute coordinates | deviations |", "|---|---|---|---|"]
    for case in CASES:
        for backend in dict.fromkeys(r["backend"] for r in rows):
            a, d = by_key.get((case, backend, False)), by_key.get((case, backend, True))
            if a is None or d is None:
                continue
            lines.append(f"| {case} ({a['steps']} steps) | {backend} | {cell(a)} | {cell(d)} |")
    return "\n".join(lines) + "\n"


def _fail(message: str) -> int:
    """One line on stderr; the command's exit status for bad input."""
    print(f"python -m benchmarks.far_starts: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    """Run the grid (or render a saved one) and print one line per run."""
    from ltv_mpc import available_backends

    p = argparse.ArgumentParser(prog="python -m benchmarks.far_starts", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backends", default="osqp,ipm,osqp_ipm,clarabel",
                   help="comma-separated (default: osqp,ipm,osqp_ipm,clarabel)")
    p.add_argument("--steps", type=int, default=40, help="closed-loop steps per run (default 40)")
    p.add_argument("--json", type=Path, help="save the rows here")
    p.add_argument("--render", nargs=2, type=Path, metavar=("JSON", "PAGE"),
                   help="render a saved JSON into the page's marked block and stop")
    args = p.parse_args(argv)
    if args.render:
        problem = render_block(args.render[0], args.render[1], BEGIN, END, render)
        return 0 if problem is None else _fail(f"--render: {problem}")
    if args.steps < 1:
        return _fail(f"--steps: got {args.steps}, expected an integer >= 1")
    backends = args.backends.split(",")
    unknown = [b for b in backends if b not in available_backends()]
    if unknown:
        return _fail(f"--backends: got {unknown[0]!r}, expected one of "
                     f"{', '.join(available_backends())}")
    problem = None if args.json is None else writable(args.json)
    if problem is not None:
        return _fail(f"--json: {problem}")
    rows = []
    for backend in backends:
        for case in CASES:
            for deviations in (False, True):
                r = run_case(case, backend, deviations, args.steps)
                rows.append(r)
                print(f"{case:6s} {backend:10s} deviations={deviations!s:5s} "
                      f"plant {r['plant_excess']:.2g} plan {r['plan_excess']:.3g} "
                      f"iterations {r['iterations_sum']} (max {r['iterations_max']}) "
                      f"fallbacks {r['fallback_steps']}", flush=True)
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
