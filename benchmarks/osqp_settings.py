"""OSQP settings on the closed loop: how each candidate changes speed, iterations and the result.

Each candidate (a JSON object of OSQP settings, optionally with ``"options"`` for
:class:`ltv_mpc.MPCOptions`) applies to one vehicle (``--agent``, default the quadcopter), over
that vehicle's defaults (``Model.solver_settings``, so ``{}`` is what the
vehicle runs with), and runs two closed loops of it with ``solver="osqp"``:

* the benchmark's single-agent loop of ``nominal`` (40 steps from the scenario's start toward
  theta(t0), the loop of ``ltv-mpc bench``), and
* the core-engine loop (:mod:`benchmarks.core_loop`: 200 steps from rest at its start to 0);

and the ``wind`` scenario (Algorithm 1, both agents, the candidate applied to the chosen
vehicle only; theta renegotiated during the gust), plus, for a vehicle that ``wind`` does not
disturb (the boat), ``wind-<vehicle>``: the same scenario with the gust on that vehicle instead
(:data:`OWN_GUST`). It prints the median and p99 step time (the
whole ``MPC.solve`` call; the agent's step in the scenario), the median, maximum and total ADMM
iterations of the vehicle, the closed-loop cost (eq. 5 on the actual trajectory) and the final
distance to theta (the loops), the theta updates and the landing offset (the scenario).
``"options"`` applies to the loops only. In each loop the candidates' controllers advance in
lockstep (one step of each in turn, the order rotating), so the machine's drifts hit them
alike; the scenario runs candidate after candidate. With ``--repeats R`` everything runs R
rounds, and the loops' times are also given as the per-step minimum over the rounds (the
machine's noise removed). Compare a candidate's iterations and cost to the default's, and its
times only to those of the same round (or to the per-step minima).

Usage::

    python -m benchmarks.osqp_settings '{}' '{"check_termination": 1}' '{"scaling": 0}'
    python -m benchmarks.osqp_settings --agent boat '{}' '{"scaling": 1}'
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
import time
from typing import Any

import numpy as np

from ltv_mpc import MPC, paper_cost
from ltv_mpc.discretize import rollout
from ltv_mpc.models import Boat, Quadcopter
from ltv_mpc.solvers import model_settings

#: The paper's two vehicles, named by their classes (a vehicle is a plug-in).
QUAD, BOAT = Quadcopter.kind, Boat.kind


def _lockstep(mpcs: list[MPC], x0: np.ndarray, theta: np.ndarray,
              steps: int) -> list[dict[str, Any]]:
    """The same closed loop under every candidate's controller, advanced in lockstep (one step
    of each in turn, the order rotating from step to step), so that the machine's drifts and
    the position in the round hit the candidates alike."""
    model = mpcs[0].model
    xs = [np.asarray(x0, dtype=float) for _ in mpcs]
    X: list[list[np.ndarray]] = [[x] for x in xs]
    U: list[list[np.ndarray]] = [[] for _ in mpcs]
    times: list[list[float]] = [[] for _ in mpcs]
    iters: list[list[int]] = [[] for _ in mpcs]
    n = len(mpcs)
    for k in range(steps):
        for i in [(k + j) % n for j in range(n)]:  # the order rotates: none always first
            mpc = mpcs[i]
            t0 = time.perf_counter()
            plan = mpc.solve(xs[i], theta)
            times[i].append(1e3 * (time.perf_counter() - t0))
            iters[i].append(plan.iterations)
            xs[i] = rollout(model, xs[i], np.tile(plan.first_input, (10, 1)), mpc.dt / 10)[-1]
            X[i].append(xs[i])
            U[i].append(plan.first_input)
    x_bar, u_bar = model.steady_state(theta)
    out = []
    for i, mpc in enumerate(mpcs):
        t, it = np.array(times[i][1:]), np.array(iters[i][1:])
        cost = paper_cost(np.array(X[i]), np.array(U[i]), x_bar, u_bar, mpc.Q, mpc.R, None,
                          mpc.dt)
        out.append({"times": t, "iterations": it,
                    "median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
                    "iterations_median": float(np.median(it)),
                    "iterations_total": int(it.sum()), "cost": cost,
                    "final_error_m": float(np.linalg.norm(model.C @ xs[i] - model.C @ x_bar))})
    return out


AGENTS = (QUAD, BOAT)


def loops(agent: str = QUAD) -> list[tuple[str, Any, np.ndarray, np.ndarray, int, Any]]:
    """The two loops of vehicle ``agent``: (name, model, x0, theta, steps, (Q, R))."""
    from benchmarks import core_loop
    from sim.bench import bench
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


#: The ``wind`` scenario's gust (8 m/s^2 for 1.5 s) acts on the quadcopter. For another vehicle
#: the tool also runs ``wind`` with a gust on that vehicle instead, scaled to its authority:
#: 1.5 m/s^2 lateral on the boat, whose lateral force is bounded by 1 m/s^2 (it must turn to
#: hold its course).
OWN_GUST = {BOAT: (0.0, 1.5, 0.0)}


def scenarios(agent: str) -> list[tuple[str, Any]]:
    """The scenarios of vehicle ``agent``: ``wind``, and ``wind`` with the gust on ``agent``
    (named ``wind-<agent>``) when ``wind`` does not disturb it."""
    from sim.scenario import WindSpec, load_scenario

    wind = load_scenario("wind")
    i = [a.kind for a in wind.agents].index(agent)
    out = [("wind", wind)]
    if all(w.agent != i for w in wind.winds):
        own = tuple(WindSpec(agent=i, start=w.start, stop=w.stop, acceleration=OWN_GUST[agent])
                    for w in wind.winds)
        out.append((f"wind-{agent}", wind.replace(name=f"wind-{agent}", winds=own)))
    return out


def _wind(settings: dict[str, Any], agent: str, scenario: Any) -> dict[str, Any]:
    """A scenario of :func:`scenarios` with these OSQP settings for ``agent``: its statistics."""
    from sim.runner import run_scenario

    i = [a.kind for a in scenario.agents].index(agent)
    run = run_scenario(scenario, solver="osqp", settings_by_kind={agent: settings})
    trace = run.log.agent(i)
    t = np.asarray(trace.timing.agent[1:], dtype=float)
    it = np.asarray(trace.iterations[1:])
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
            "max_ms": float(t.max()), "iterations_median": float(np.median(it)),
            "iterations_max": int(it.max()), "iterations_total": int(it.sum()),
            "theta_updates": run.summary["theta_updates"], "landed": run.summary["landed"],
            "offset_m": float("nan") if run.summary["landing_offset_xy"] is None
            else float(run.summary["landing_offset_xy"])}


#: The vehicles by kind, for the tuned settings of the one the candidates apply to.
_MODELS = {cls.kind: cls for cls in (Quadcopter, Boat)}


def main(argv: list[str] | None = None) -> int:
    """Run every candidate on both loops and print one line per candidate, loop and round."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("candidates", nargs="*", default=["{}"],
                        help='JSON objects of OSQP settings (an "options" key: MPCOptions)')
    parser.add_argument("--agent", choices=AGENTS, default=QUAD,
                        help="the vehicle the candidates apply to (default: quadcopter)")
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args(argv)
    candidates = [json.loads(c) for c in args.candidates]
    print(f"# {args.agent}: candidates over its defaults, DEFAULT_SETTINGS updated with "
          f"{json.dumps(model_settings('osqp', _MODELS[args.agent]))}", flush=True)
    rounds: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for rnd in range(args.repeats):
        for name, model, x0, theta, steps, (Q, R) in loops(args.agent):
            mpcs = [MPC(model, horizon=3.0, dt=0.1, Q=Q, R=R, solver="osqp",
                        solver_settings={k: v for k, v in c.items() if k != "options"},
                        options=c.get("options")) for c in candidates]
            for j, (cand, r) in enumerate(zip(candidates, _lockstep(mpcs, x0, theta, steps),
                                              strict=True)):
                rounds.setdefault((name, j), []).append(r)
                print(f"round {rnd} {json.dumps(cand):48s} {name:10s} "
                      f"median {r['median_ms']:.3f} ms  p99 {r['p99_ms']:.2f} ms  "
                      f"iterations {r['iterations_median']:.0f} (total "
                      f"{r['iterations_total']})  cost {r['cost']:.3f}  "
                      f"final {r['final_error_m']:.1e} m", flush=True)
        for (sname, scenario), cand in itertools.product(scenarios(args.agent), candidates):
            if "options" in cand:  # the scenario builds its own controllers: not applied
                print(f"round {rnd} {json.dumps(cand):48s} {sname:10s} "
                      "skipped (\"options\" apply to the loops only)", flush=True)
                continue
            w = _wind(dict(cand), args.agent, scenario)
            print(f"round {rnd} {json.dumps(cand):48s} {sname:10s} "
                  f"median {w['median_ms']:.3f} ms  p99 {w['p99_ms']:.2f} ms  "
                  f"max {w['max_ms']:.2f} ms  iterations {w['iterations_median']:.0f} "
                  f"(max {w['iterations_max']}, total {w['iterations_total']})  "
                  f"updates {w['theta_updates']}  landed {w['landed']}  "
                  f"offset {w['offset_m']:.3f} m", flush=True)
    if args.repeats > 1:
        for (name, j), runs in rounds.items():
            if not all(np.array_equal(r["iterations"], runs[0]["iterations"]) for r in runs):
                print(f"min of {len(runs)} rounds {json.dumps(candidates[j]):40s} {name:10s} "
                      "skipped (the rounds made different iterations: not the same run)",
                      flush=True)
                continue
            least = np.min(np.stack([r["times"] for r in runs]), axis=0)
            print(f"min of {len(runs)} rounds {json.dumps(candidates[j]):40s} {name:10s} "
                  f"median {np.median(least):.3f} ms  p99 {np.percentile(least, 99):.2f} ms",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
