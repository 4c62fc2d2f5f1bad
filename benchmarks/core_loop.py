"""Timing of one agent's real-time loop (issue "core engine"): every backend, in one run.

Runs the closed loop of the core-engine tests on the nonlinear plant (RK4 substeps of 10 ms):
the quadcopter from rest at [4, 2, 5] and the boat from [-3, -1.5], both to theta = [0, 0, 0],
for ``--steps`` samples (default 200, the 20 s of the test), per backend, the two vehicles in
lockstep (one step of each in turn, the order alternating, so that their ratio is measured
under the same machine state). It prints median and p99 of the per-step time split into
linearize / assemble / solve (``step`` is their sum; ``in_solver`` is the part of ``solve`` the
solver's own timer counts, OSQP's ``run_time``: its data update with the KKT refactorization,
and the solve), over the whole loop and over the approach alone (until the output is within
0.1 m of theta; after that the vehicle holds its position and most steps take one or two ADMM
iterations). The ``osqp_fresh`` backend sets OSQP up afresh at every step: the naive path, the
in-run reference. Each vehicle runs with the backend's defaults for it (OSQP has settings tuned
for the boat, ``Boat.solver_settings``); ``osqp@generic`` runs OSQP with
its generic defaults for both vehicles, so the boat/quadcopter ratio is printed for the same
settings too. The first (cold-start) step is excluded from the statistics and reported apart.
BLAS and OpenMP are pinned to one thread (:func:`sim.bench.threads.pinned_threads`).
Each loop runs ``--repeats`` times from scratch, the backends interleaved (every backend once
per round); the statistics pool the repeats, and, the loop being deterministic, the per-step
minimum over the repeats gives the same figures with the machine's noise (other processes,
frequency changes) removed. Pooled medians of different backends also depend on their place in
the round; compare backends by the per-step minimum.

Usage::

    python -m benchmarks.core_loop [--steps 200] [--repeats 3]
                                   [--backends osqp,osqp_fresh,osqp@generic,clarabel,...]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

from ltv_mpc import MPC, Boat, Quadcopter, available_backends
from ltv_mpc.discretize import rollout
from ltv_mpc.errors import bad_value
from ltv_mpc.solvers import make_backend, model_settings

#: The paper's two vehicles, named by their classes (a vehicle is a plug-in).
QUAD, BOAT = Quadcopter.kind, Boat.kind

WEIGHTS = {QUAD: ([30, 30, 6, 1, 1, 1, 1, 1, 1], [1, 1, 1, 1]),
           BOAT: ([5, 5, 1, 1, 1, 1], [1, 1, 1])}
STARTS = {QUAD: [4.0, 2.0, 5.0], BOAT: [-3.0, -1.5]}
THETA = np.zeros(3)
REACHED_M = 0.1
PHASES = ("linearize", "assemble", "solve", "step", "in_solver")


def _stats(arr: np.ndarray) -> dict[str, dict[str, float]]:
    if arr.shape[0] == 0:
        return {name: {"median": float("nan"), "p99": float("nan")} for name in PHASES}
    out = {}
    for i, name in enumerate(PHASES):
        col = arr[:, i]
        if name == "in_solver":  # NaN where the solver has no timer or a solve raised
            col = col[np.isfinite(col)]
        if col.size == 0:
            out[name] = {"median": float("nan"), "p99": float("nan")}
        else:
            out[name] = {"median": float(np.median(col)), "p99": float(np.percentile(col, 99))}
    return out


def backend_settings(label: str, model: Any) -> tuple[str, dict[str, Any]]:
    """The solver and settings of a backend label for a vehicle (a model or its class).

    ``NAME`` runs the backend with its defaults for the vehicle (its tuned settings, if it has
    any: ``model.solver_settings``, :func:`ltv_mpc.solvers.model_settings`);
    ``NAME@generic`` runs it with the backend's
    generic defaults for every vehicle (the tuned keys set back to them), the like-for-like
    reference.
    """
    solver, _, variant = label.partition("@")
    if variant not in ("", "generic"):
        raise bad_value("backends", label, "NAME or NAME@generic")
    if not variant:
        return solver, {}
    generic = make_backend(solver).settings
    tuned = model_settings(solver, model)
    missing = sorted(set(tuned) - set(generic))
    if missing:  # the tuned value would stay: "generic" would not be generic
        raise bad_value("backends", label,
                        f"a backend whose defaults set every tuned key (no default for "
                        f"{', '.join(missing)})")
    return solver, {k: generic[k] for k in tuned}


def _lockstep(models: list[Any], backend: str, steps: int,
              ) -> list[tuple[np.ndarray, int | None, float]]:
    """The closed loops of several agents advanced in turn, step by step, so that every agent
    sees the same state of the machine (the ratios between them are then not hit by its drifts);
    the order rotates from step to step, so that none always runs first (or last).

    Per agent: rows (linearize, assemble, solve, step, in_solver, iterations, fallback) per
    step, the step at which the output is within 0.1 m of theta (``None`` if never), and the
    final error.
    """
    mpcs, xs, targets = [], [], []
    for model in models:
        Q, R = WEIGHTS[model.kind]
        solver, settings = backend_settings(backend, model)
        mpcs.append(MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver=solver,
                        solver_settings=settings))
        x = np.zeros(model.nx)
        start = STARTS[model.kind]
        x[: len(start)] = start
        xs.append(x)
        targets.append(model.C @ model.H_x @ THETA)
    rows: list[list[tuple[float, ...]]] = [[] for _ in models]
    reached: list[int | None] = [None for _ in models]
    n = len(models)
    for k in range(steps):
        for i in [(k + j) % n for j in range(n)]:  # the order rotates: no agent always first
            model, mpc = models[i], mpcs[i]
            plan = mpc.solve(xs[i], THETA)
            t = plan.timing
            rows[i].append((t["linearize"], t["assemble"], t["solve"],
                            t["linearize"] + t["assemble"] + t["solve"], t["in_solver"],
                            plan.iterations, plan.fallback))
            xs[i] = rollout(model, xs[i], np.tile(plan.first_input, (10, 1)), 0.01)[-1]
            if reached[i] is None and np.linalg.norm(model.C @ xs[i] - targets[i]) <= REACHED_M:
                reached[i] = k + 1
    return [(np.array(rows[i], dtype=float), reached[i],
             float(np.linalg.norm(model.C @ xs[i] - targets[i])))
            for i, model in enumerate(models)]


def _record(model: Any, backend: str, steps: int,
            runs: list[tuple[np.ndarray, int | None, float]]) -> dict[str, Any]:
    """Statistics of the repeats of one agent's loop (see :func:`run_loops`)."""
    arrays = [r[0] for r in runs]
    reached = runs[0][1]
    k_end = (reached if reached is not None else steps)
    pooled = np.concatenate([a[1:] for a in arrays])
    approach = np.concatenate([a[1:k_end] for a in arrays])
    same = all(np.array_equal(a[:, 5], arrays[0][:, 5]) for a in arrays)
    record: dict[str, Any] = {
        "agent": model.kind, "backend": backend, "steps": steps, "repeats": len(runs),
        "cold_start_ms": float(np.median([a[0, 3] for a in arrays])), **_stats(pooled),
        "approach": {"steps": k_end - 1, **_stats(approach)},
        "deterministic": bool(same),
        "reached_s": None if reached is None else round(0.1 * reached, 1),
        "iterations_median": float(np.median(arrays[0][1:, 5])),
        "fallbacks": int(sum(a[:, 6].sum() for a in arrays)),
        "final_error_m": runs[0][2]}
    if same and len(runs) > 1:
        least = np.min(np.stack([a[1:] for a in arrays]), axis=0)
        record["min_of_repeats"] = {**_stats(least), "approach": _stats(least[: k_end - 1])}
    return record


def run_loops(models: list[Any], backend: str, steps: int,
              repeats: int = 1) -> list[dict[str, Any]]:
    """The agents' closed loops with one backend, in lockstep, ``repeats`` times from scratch.

    One record per agent with statistics over steps 1..steps-1 (the cold start excluded) of every
    repeat pooled (``linearize``, ``assemble``, ``solve``, ``step``), the same over the approach
    alone (``approach``: steps 1..k, k the first step whose output is within 0.1 m of theta) and,
    when the repeats made the same iterations at every step (the loop is deterministic), over
    the per-step minimum across repeats (``min_of_repeats``, the machine's noise removed).
    """
    runs = [_lockstep(models, backend, steps) for _ in range(max(repeats, 1))]
    return [_record(model, backend, steps, [r[i] for r in runs])
            for i, model in enumerate(models)]


def run_interleaved(models: list[Any], backends: list[str], steps: int,
                    repeats: int = 1) -> list[dict[str, Any]]:
    """:func:`run_loops` for several backends, the repeats interleaved: round r runs every
    backend once before round r + 1, so that a slow spell of the machine falls on all of them
    alike (the warm/fresh ratio compares the same conditions)."""
    runs: dict[str, list[list[tuple[np.ndarray, int | None, float]]]] = {b: [] for b in backends}
    for _ in range(max(repeats, 1)):
        for backend in backends:
            runs[backend].append(_lockstep(models, backend, steps))
    return [_record(model, backend, steps, [r[i] for r in runs[backend]])
            for backend in backends for i, model in enumerate(models)]


def main(argv: list[str] | None = None) -> int:
    """Run every requested backend for both agents and print a table (and JSON with --json)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3,
                        help="closed loops per backend (statistics pool them)")
    parser.add_argument("--backends", default=",".join(
        [b for b in available_backends() if b not in ("osqp_qpsolvers",)] + ["osqp@generic"]),
                        help="comma-separated backend names; NAME@generic runs NAME with its "
                             "generic defaults for both vehicles (no per-vehicle tuning)")
    parser.add_argument("--json", default=None)
    args = parser.parse_args(argv)
    from sim.bench.threads import pinned_threads

    with pinned_threads(1):  # BLAS and OpenMP on one thread, as in `ltv-mpc bench`
        records = run_interleaved([Quadcopter(), Boat()], args.backends.split(","), args.steps,
                                  args.repeats)
    for r in sorted(records, key=lambda rec: rec["agent"] != QUAD):
        a = r["approach"]
        mn = r.get("min_of_repeats", {}).get("step", {})
        nan = float("nan")
        print(f"{r['agent']:10s} {r['backend']:14s} step {r['step']['median']:7.3f} ms "
              f"(p99 {r['step']['p99']:7.3f})  lin {r['linearize']['median']:.3f}  "
              f"asm {r['assemble']['median']:.3f}  solve {r['solve']['median']:.3f} "
              f"(in solver {r['in_solver']['median']:.3f})  "
              f"iters {r['iterations_median']:.0f}  fallbacks {r['fallbacks']}  "
              f"error {r['final_error_m']:.1e} m  | approach ({a['steps']} steps, reached "
              f"{r['reached_s']} s): step {a['step']['median']:7.3f} ms "
              f"(p99 {a['step']['p99']:7.3f})  | min of repeats: step "
              f"{mn.get('median', nan):7.3f} ms (p99 {mn.get('p99', nan):.3f})", flush=True)
    by = {(r["agent"], r["backend"]): r for r in records}
    for title, key in (("pooled repeats", None), ("per-step minimum of repeats", "min_of_repeats")):
        def med(agent: str, backend: str, approach: bool, key: str | None = key,
                phase: str = "step") -> float:
            r = by[agent, backend] if key is None else by[agent, backend].get(key)
            if r is None:
                return float("nan")
            return float((r["approach"] if approach else r)[phase]["median"])

        if (QUAD, "osqp") in by and (QUAD, "osqp_fresh") in by:
            loop = med(QUAD, "osqp_fresh", False) / med(QUAD, "osqp", False)
            appr = med(QUAD, "osqp_fresh", True) / med(QUAD, "osqp", True)
            print(f"[{title}] osqp warm vs set-up-every-step (quadcopter): {loop:.2f}x over the "
                  f"loop, {appr:.2f}x over the approach")
        for label in ("osqp", "osqp@generic"):
            if (BOAT, label) not in by or (QUAD, label) not in by:
                continue
            loop = med(BOAT, label, False) / med(QUAD, label, False)
            appr = med(BOAT, label, True) / med(QUAD, label, True)
            print(f"[{title}] boat step / quadcopter step ({label}): {loop:.2f} over the "
                  f"loop, {appr:.2f} over the approach")
            inside = (med(BOAT, label, False, phase="in_solver")
                      / med(QUAD, label, False, phase="in_solver"))
            print(f"[{title}] boat / quadcopter time inside OSQP ({label}; its own timer: "
                  f"update, refactorization and solve): {inside:.2f} over the loop")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(records, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
