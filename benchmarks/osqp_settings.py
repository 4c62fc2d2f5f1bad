"""OSQP settings on the closed loop: how each candidate changes speed, iterations and the result.

Each candidate (a JSON object of OSQP settings, optionally with ``"options"`` for
:class:`ltv_mpc.MPCOptions`) applies to one vehicle (``--agent``, default the quadcopter), over
that vehicle's defaults (:data:`ltv_mpc.solvers.osqp_.VEHICLE_SETTINGS`, so ``{}`` is what the
vehicle runs with), and runs two closed loops of it with ``solver="osqp"``:

* the benchmark's single-agent loop of ``nominal`` (40 steps from the scenario's start toward
  theta(t0), the loop of ``ltv-mpc bench``), and
* the core-engine loop (:mod:`benchmarks.core_loop`: 200 steps from rest at its start to 0);

and the ``wind`` scenario (Algorithm 1, both agents, the candidate applied to the chosen
vehicle only; theta renegotiated during the gust). It prints the median and p99 step time (the
whole ``MPC.solve`` call; the agent's step in the scenario), the median, maximum and total ADMM
iterations of the vehicle, the closed-loop cost (eq. 5 on the actual trajectory) and the final
distance to theta (the loops), the theta updates and the landing offset (the scenario).
``"options"`` applies to the loops only. Candidates run in turn, ``--repeats`` times each,
interleaved, so the machine's drifts hit them alike; compare a candidate's iterations and cost
to the default's, and its times only to those of the same round.

Usage::

    python -m benchmarks.osqp_settings '{}' '{"check_termination": 1}' '{"scaling": 0}'
    python -m benchmarks.osqp_settings --agent boat '{}' '{"scaling": 1}'
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

import numpy as np

from ltv_mpc import MPC
from ltv_mpc.discretize import rollout
from ltv_mpc.solvers import vehicle_settings


def _loop(mpc: MPC, x0: np.ndarray, theta: np.ndarray, steps: int) -> dict[str, Any]:
    model = mpc.model
    x = np.asarray(x0, dtype=float)
    X, U, times, iters = [x], [], [], []
    for _ in range(steps):
        t0 = time.perf_counter()
        plan = mpc.solve(x, theta)
        times.append(1e3 * (time.perf_counter() - t0))
        iters.append(plan.iterations)
        x = rollout(model, x, np.tile(plan.first_input, (10, 1)), mpc.dt / 10)[-1]
        X.append(x)
        U.append(plan.first_input)
    t = np.array(times[1:])
    it = np.array(iters[1:])
    x_bar, u_bar = model.steady_state(theta)
    Xa, Ua = np.array(X[:-1]), np.array(U)
    cost = mpc.dt * float(np.einsum("ki,ij,kj->", Xa - x_bar, mpc.Q, Xa - x_bar)
                          + np.einsum("ki,ij,kj->", Ua - u_bar, mpc.R, Ua - u_bar))
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
            "iterations_median": float(np.median(it)), "iterations_total": int(it.sum()),
            "cost": cost, "final_error_m": float(np.linalg.norm(model.C @ x - model.C @ x_bar))}


AGENTS = ("quadcopter", "boat")


def loops(agent: str = "quadcopter") -> list[tuple[str, Any, np.ndarray, np.ndarray, int, Any]]:
    """The two loops of vehicle ``agent``: (name, model, x0, theta, steps, (Q, R))."""
    from benchmarks import bench, core_loop
    from sim.scenario import load_scenario

    s = load_scenario("nominal")
    setup = next(x for x in bench.single_agent_setups(s) if x.kind == agent)
    model = setup.model
    x_core = np.zeros(model.nx)
    start = core_loop.STARTS[agent]
    x_core[: len(start)] = start
    Q, R = core_loop.WEIGHTS[agent]
    return [("bench-loop", model, setup.x0, setup.theta, 40,
             (setup.spec.Q_diagonal, setup.spec.R_diagonal)),
            ("core-loop", model, x_core, core_loop.THETA, 200, (Q, R))]


def _wind(settings: dict[str, Any], agent: str = "quadcopter") -> dict[str, Any]:
    """The ``wind`` scenario with these OSQP settings for ``agent``: its step statistics."""
    from sim.runner import run_scenario
    from sim.scenario import load_scenario

    scenario = load_scenario("wind")
    i = [a.kind for a in scenario.agents].index(agent)
    run = run_scenario(scenario, solver="osqp", settings_by_kind={agent: settings})
    t = np.asarray(run.arrays[f"agent{i}_timing_agent"][1:], dtype=float)
    it = np.asarray(run.arrays[f"agent{i}_iterations"][1:])
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
            "max_ms": float(t.max()), "iterations_median": float(np.median(it)),
            "iterations_max": int(it.max()), "iterations_total": int(it.sum()),
            "theta_updates": run.summary["theta_updates"], "landed": run.summary["landed"],
            "offset_m": float(run.summary["landing_offset_xy"])}


def main(argv: list[str] | None = None) -> int:
    """Run every candidate on both loops and print one line per candidate, loop and round."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("candidates", nargs="*", default=["{}"],
                        help='JSON objects of OSQP settings (an "options" key: MPCOptions)')
    parser.add_argument("--agent", choices=AGENTS, default="quadcopter",
                        help="the vehicle the candidates apply to (default: quadcopter)")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    candidates = [json.loads(c) for c in args.candidates]
    print(f"# {args.agent}: candidates over its defaults, DEFAULT_SETTINGS updated with "
          f"{json.dumps(vehicle_settings('osqp', args.agent))}", flush=True)
    for rnd in range(args.repeats):
        for cand in candidates:
            settings = {k: v for k, v in cand.items() if k != "options"}
            for name, model, x0, theta, steps, (Q, R) in loops(args.agent):
                mpc = MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="osqp",
                          solver_settings=settings, options=cand.get("options"))
                r = _loop(mpc, x0, theta, steps)
                print(f"round {rnd} {json.dumps(cand):48s} {name:10s} "
                      f"median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.2f} ms  "
                      f"iterations {r['iterations_median']:.0f} (total {r['iterations_total']})  "
                      f"cost {r['cost']:.3f}  final {r['final_error_m']:.1e} m", flush=True)
            if "options" in cand:  # the scenario builds its own controllers: not applied
                print(f"round {rnd} {json.dumps(cand):48s} {'wind':10s} "
                      "skipped (\"options\" apply to the loops only)", flush=True)
                continue
            w = _wind(settings, args.agent)
            print(f"round {rnd} {json.dumps(cand):48s} {'wind':10s} "
                  f"median {w['median_ms']:.3f} ms  p99 {w['p99_ms']:.2f} ms  "
                  f"max {w['max_ms']:.2f} ms  iterations {w['iterations_median']:.0f} "
                  f"(max {w['iterations_max']}, total {w['iterations_total']})  "
                  f"updates {w['theta_updates']}  landed {w['landed']}  "
                  f"offset {w['offset_m']:.3f} m", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
