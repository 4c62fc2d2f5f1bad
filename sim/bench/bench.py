"""Timing benchmark of the warm-started closed loop: ``ltv-mpc bench``.

Three measurements, all in one run so that every ratio compares numbers from the same machine
state:

scenario loop
    The scenario's multi-agent closed loop (Algorithm 1, :func:`sim.runner.run_scenario`),
    ``repeats`` times per QP backend, the backends interleaved; every controller step of every
    agent is timed, split into ``linearize``, ``assemble``, ``solve`` and ``trigger``, and
    ``step`` (the agent's whole step).
single-agent loop
    Each vehicle alone from the scenario's initial state toward the fixed ``theta(t0)`` on the
    undisturbed RK4 plant (:func:`sim.bench.baselines.closed_loop`), run by every backend and
    by the baselines (IPOPT NMPC, qpmpc + DAQP), ``repeats`` times, all of them interleaved.
    Speed-ups (ratio of medians) and closed-loop cost gaps are computed in this loop, so that
    they compare like with like (the scenario records' speed-up uses the same baseline medians).

Step statistics and deadline misses pool the repeats; where the repeats made the same
iterations at every step, ``step_ms_min_of_repeats`` takes per step the fastest repeat.
scaling
    The single-agent quadcopter loop for several horizons ``N`` (horizon ``N * dt``).

anchor (optional)
    TinyMPC beside OSQP on the hover-linearized quadcopter, in its own process
    (:mod:`sim.bench.anchor`).
end to end
    Process wall times of ``ltv-mpc simulate`` and of IPOPT's closed loop
    (:mod:`sim.bench.end_to_end`).

BLAS and OpenMP are pinned to one thread for the whole run (:mod:`sim.bench.threads`, recorded
in the machine block). Every record carries its ``tail`` (:mod:`sim.bench.tail`); the IPOPT
baseline runs with the controller's slack weight at two tolerances and ratios are quoted
against the faster (``speedup_quoted``); each baseline record lists its ``constraints``.
Statistics exclude each loop's first step (the cold start, reported as ``first_step_ms``).
The closed-loop cost is the paper's eq. 5 stage cost accumulated on the actual trajectory,
``sum_k dt (||x_k - x_bar_k||_Q^2 + ||u_k - u_bar_k||_R^2)`` with ``x_bar_k`` from the theta
the agent used at step ``k``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any, TextIO

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc import MPC, MPCOptions, available_backends, paper_cost
from ltv_mpc.errors import ConfigError
from ltv_mpc.models.base import FloatArray, Model
from sim.bench.baselines import (
    BaselineController,
    BaselinePlan,
    IpoptNMPC,
    QpmpcLTV,
    baseline_available,
    closed_loop,
)
from sim.bench.tail import TAIL_FLAGS, pooled_tail
from sim.cli.argtypes import int_at_least
from sim.records import RunLog

logger = logging.getLogger(__name__)

PROG = "ltv-mpc bench"
DEFAULT_HORIZONS = (10, 20, 30, 50, 80)
QUICK_HORIZONS = (10, 30)
CORE_BACKENDS = ("osqp_ipm", "osqp", "osqp_fresh", "clarabel")
#: The stricter per-step budget, in milliseconds (the sampling period is the other deadline).
BUDGET_MS = 10.0
PHASES = ("linearize", "assemble", "solve", "trigger")
VERSIONED = ("numpy", "scipy", "osqp", "clarabel", "qpsolvers", "casadi", "qpmpc", "daqp",
             "threadpoolctl", "tinympc")
#: IPOPT's tolerances of the baseline: its default, and the looser one that is quoted when
#: faster (every ratio is quoted against the fastest record of a baseline family).
IPOPT_TOLERANCES = (1e-8, 1e-6)
#: What each baseline's problem has of ours (which is: RK4 dynamics linearized along the
#: shifted plan, input box, state box, speed norm, terminal ellipsoid with a slack).
CONSTRAINTS = {
    "ipopt": ["nonlinear RK4 dynamics (multiple shooting)", "input box", "state box",
              "speed norm (exact)", "terminal ellipsoid (exact, with the controller's slack "
              "weight)"],
    "qpmpc": ["RK4 dynamics linearized along the shifted previous plan", "input box",
              "state box (through the linearized dynamics)",
              "terminal inner polytope of the ellipsoid (hard; dropped on steps where it is "
              "infeasible, counted in terminal_dropped_steps)",
              "no speed norm (qpmpc has no second-order cone)",
              "no terminal slack (qpmpc's decision variables are the inputs only)"],
}


# -- statistics and cost ----------------------------------------------------------------------
def step_stats(values: ArrayLike) -> dict[str, float]:
    """Median, 90th, 99th percentile and maximum of the finite values (``nan`` if none)."""
    v = np.asarray(values, dtype=float).ravel()
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {k: float("nan") for k in ("median", "p90", "p99", "max")}
    return {"median": float(np.median(v)), "p90": float(np.percentile(v, 90)),
            "p99": float(np.percentile(v, 99)), "max": float(np.max(v))}


def closed_loop_cost(model: Model, X: ArrayLike, U: ArrayLike, thetas: ArrayLike,
                     Q: ArrayLike, R: ArrayLike, dt: float) -> float:
    """The eq. 5 stage cost accumulated on an actual trajectory.

    .. math::

        J = \\sum_{k=0}^{K-1} \\delta \\left(\\|x_k - \\bar x_k\\|_Q^2
            + \\|u_k - \\bar u_k\\|_R^2\\right),
        \\quad (\\bar x_k, \\bar u_k) = (H_x \\theta_k, H_u \\theta_k).

    Parameters
    ----------
    model
        The vehicle model (for ``steady_state``).
    X
        States, shape (K, nx) or (K + 1, nx) (a final state is ignored).
    U
        Applied inputs, shape (K, nu).
    thetas
        Rendezvous point used at each step, shape (K, 3), or (3,) when fixed.
    Q, R
        Weights: diagonals or matrices.
    dt
        Sampling period, in seconds.
    """
    inputs: FloatArray = np.atleast_2d(np.asarray(U, dtype=float))
    K = inputs.shape[0]
    states: FloatArray = np.asarray(X, dtype=float)[:K]
    th = np.asarray(thetas, dtype=float)
    th = np.broadcast_to(th, (K, 3)) if th.ndim == 1 else th[:K]
    x_bar, u_bar = th @ model.H_x.T, th @ model.H_u.T
    return paper_cost(states, inputs, x_bar, u_bar, _weight(Q), _weight(R), None, dt)


def _weight(W: ArrayLike) -> FloatArray:
    arr = np.asarray(W, dtype=float)
    return np.diag(arr) if arr.ndim == 1 else arr


def deadline_misses(step_ms: ArrayLike, period_ms: float,
                    budget_ms: float = BUDGET_MS) -> dict[str, int]:
    """Steps slower than the sampling period and than the stricter budget."""
    v = np.asarray(step_ms, dtype=float)
    return {f"period_{period_ms:g}ms": int(np.sum(v > period_ms)),
            f"budget_{budget_ms:g}ms": int(np.sum(v > budget_ms))}


def machine_info() -> dict[str, Any]:
    """CPU, cores, Python and the versions of the numerical packages."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    versions: dict[str, str | None] = {}
    for name in VERSIONED:
        try:
            versions[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            versions[name] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "platform": platform.platform(), "versions": versions}


# -- configuration ----------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class BenchConfig:
    """What one benchmark run measures."""

    scenario: Any
    backends: tuple[str, ...]
    horizons: tuple[int, ...]
    single_steps: int
    scaling_steps: int
    baselines: bool = True
    budget_ms: float = BUDGET_MS
    boat_baseline: bool = True
    scaling_backends: tuple[str, ...] = ("osqp", "clarabel")
    repeats: int = 1
    anchor: bool = False
    end_to_end_runs: int = 0
    threads: int = 1


def default_backends(quick: bool) -> tuple[str, ...]:
    """All installed backends, or the core ones and one qpsolvers backend with ``quick``."""
    installed = available_backends()
    extra = [b for b in installed if b not in CORE_BACKENDS]
    core = tuple(b for b in CORE_BACKENDS if b in installed)
    if quick:
        preferred = [b for b in ("piqp", "daqp", "proxqp") if b in extra] or extra
        return core + tuple(preferred[:1])
    return core + tuple(extra)


# -- measurements -----------------------------------------------------------------------------
def _agent_record(runs: list[RunLog], i: int, kind: str, backend: str,
                  model: Model, spec: Any, dt: float, budget_ms: float,
                  landed: bool | None, loop: str,
                  flags: list[dict[str, np.ndarray]] | None = None) -> dict[str, Any]:
    """Agent ``i``'s record over the repeats of the scenario run (their records, ``runs``).

    Step statistics pool the repeats, each one's first step (the cold start) excluded; when the
    repeats made the same ADMM iterations at every step (the run is deterministic) the per-step
    minimum over them gives ``step_ms_min_of_repeats``. Cost and iterations are the first run's.
    ``flags`` (per repeat, the arrays of :data:`sim.bench.tail.TAIL_FLAGS`) classify the tail.
    """
    traces = [r.agent(i) for r in runs]
    first = traces[0]
    steps = [np.asarray(tr.timing.agent, dtype=float) for tr in traces]
    step = steps[0]
    rest = np.concatenate([t[1:] for t in steps])
    cost = closed_loop_cost(model, first.x, first.u, first.theta, spec.Q_diagonal,
                            spec.R_diagonal, dt)
    iters = np.asarray(first.iterations, dtype=float)
    record: dict[str, Any] = {
        "agent": kind, "agent_index": i, "backend": backend, "loop": loop,
        "steps": len(step), "repeats": len(runs),
        "first_step_ms": float(np.median([t[0] for t in steps])) if len(step) else None,
        "step_ms": step_stats(rest),
        "phases_ms": {p: step_stats(np.concatenate(
            [np.asarray(tr.timing.phase(p), dtype=float)[1:] for tr in traces]))["median"]
            for p in PHASES},
        "iterations": {"median": float(np.median(iters)), "max": int(np.max(iters))},
        "deadline_misses": deadline_misses(rest, 1e3 * dt, budget_ms),
        "tail": pooled_tail(steps, flags),
        "closed_loop_cost": cost, "landed": landed,
        "speedup": {}, "cost_gap_pct": {},
        "_samples": rest.tolist(),
    }
    same = all(np.array_equal(np.asarray(tr.iterations), iters) for tr in traces)
    if same and len(runs) > 1:
        record["step_ms_min_of_repeats"] = step_stats(
            np.min(np.stack([t[1:] for t in steps]), axis=0))
        record["speedup_min_of_repeats"] = {}
    return record


class StepFlags:
    """``on_step`` callback of :func:`sim.runner.run_scenario`: the tail flags of every step.

    Per agent, the arrays of :data:`sim.bench.tail.TAIL_FLAGS`: ``negotiating``
    (``StepInfo.negotiating``), ``theta_moved`` (the OCP's theta differs from the previous
    step's, or the agent moved theta at this step) and ``cuts_resolved``
    (``Plan.terminal.resolves > 0``).
    """

    def __init__(self) -> None:
        self._flags: list[dict[str, list[bool]]] = []
        self._theta: list[FloatArray] = []

    def __call__(self, info: Any) -> None:
        """Record the step ``info`` (a :class:`sim.runner.StepInfo`)."""
        for i, report in enumerate(info.reports):
            if i == len(self._flags):
                self._flags.append({name: [] for name in TAIL_FLAGS})
                self._theta.append(np.asarray(report.theta, dtype=float).copy())
            theta = np.asarray(report.theta, dtype=float)
            moved = bool(report.updated) or not np.array_equal(theta, self._theta[i])
            self._theta[i] = theta.copy()
            flags = self._flags[i]
            flags["negotiating"].append(bool(info.negotiating))
            flags["theta_moved"].append(moved)
            flags["cuts_resolved"].append(int(report.plan.terminal.resolves) > 0)

    def agent(self, i: int) -> dict[str, np.ndarray]:
        """Agent ``i``'s flags, arrays of shape (K,)."""
        return {name: np.asarray(v, dtype=bool) for name, v in self._flags[i].items()}


def scenario_records(cfg: BenchConfig, backend: str, results: list[Any] | None = None,
                     flags: list[StepFlags] | None = None) -> list[dict[str, Any]]:
    """Records of the scenario's closed loop with one backend, one per agent.

    ``results`` are the runs to use (``run_scenario`` results, e.g. interleaved with other
    backends by :func:`run_bench`) and ``flags`` their :class:`StepFlags`; by default one run
    is made here.
    """
    from sim.runner import run_scenario

    s = cfg.scenario
    if results is None:
        collector = StepFlags()
        results = [run_scenario(s, solver=backend, on_step=collector)]
        flags = [collector]
    landed = bool(results[0].summary["landed"])
    out = []
    for i, spec in enumerate(s.agents):
        model = spec.model()
        agent_flags = [f.agent(i) for f in flags] if flags else None
        out.append(_agent_record([r.log for r in results], i, spec.kind, backend, model,
                                 spec, s.dt, cfg.budget_ms, landed, "scenario", agent_flags))
    return out


class MPCLoopController:
    """:class:`ltv_mpc.MPC` behind the baselines' ``solve(x0, theta) -> BaselinePlan``.

    The terminal radius is the MPC's ``alpha_bar`` (theta is fixed in this loop).
    """

    def __init__(self, mpc: MPC) -> None:
        self.mpc = mpc
        self.phases: dict[str, list[float]] = {p: [] for p in ("linearize", "assemble",
                                                                "solve")}
        self.cuts_resolved: list[bool] = []

    def reset(self) -> None:
        """Forget the previous plan and the recorded phases and flags."""
        self.mpc.reset()
        for values in self.phases.values():
            values.clear()
        self.cuts_resolved.clear()

    def solve(self, x0: ArrayLike, theta: ArrayLike) -> BaselinePlan:
        """One MPC step, its timing split as the baselines'."""
        t0 = time.perf_counter()
        plan = self.mpc.solve(x0, theta, alpha=self.mpc.alpha_bar)
        total = 1e3 * (time.perf_counter() - t0)
        for p, values in self.phases.items():
            values.append(float(plan.timing.get(p, float("nan"))))
        self.cuts_resolved.append(int(plan.terminal.resolves) > 0)
        status = str(plan.status.value)
        return BaselinePlan(first_input=plan.first_input, inputs=plan.inputs,
                            states=plan.states, status=status,
                            success=status in ("solved", "solved_inaccurate"),
                            iterations=int(plan.iterations), slack=0.0,
                            linearize_ms=float(plan.timing.get("linearize", 0.0)),
                            solve_ms=float(plan.timing.get("solve", 0.0)), total_ms=total)


@dataclass
class SingleAgentSetup:
    """One vehicle of the scenario alone, toward the fixed ``theta(t0)``."""

    kind: str
    model: Model
    spec: Any
    x0: FloatArray
    theta: FloatArray
    mpcs: dict[tuple[str, int], MPC] = field(default_factory=dict)


def single_agent_setups(scenario: Any) -> list[SingleAgentSetup]:
    """The single-agent loops of the scenario's agents (one per vehicle kind)."""
    from sim.fleet import group_initial_theta
    from sim.runner import initial_state

    models = [a.model() for a in scenario.agents]
    states = [initial_state(m, a) for m, a in zip(models, scenario.agents, strict=True)]
    seen: set[str] = set()
    out = []
    for i, (m, a, x) in enumerate(zip(models, scenario.agents, states, strict=True)):
        if a.kind in seen:
            continue
        seen.add(a.kind)
        theta0 = group_initial_theta(scenario, scenario.group_of(i), models, states)
        out.append(SingleAgentSetup(kind=a.kind, model=m, spec=a, x0=x, theta=theta0))
    return out


def _mpc(scenario: Any, setup: SingleAgentSetup, backend: str, N: int) -> MPC:
    from sim.agent import build_controller

    return build_controller(setup.model, horizon=round(N * scenario.dt, 9), dt=scenario.dt,
                            Q=setup.spec.Q_diagonal, R=setup.spec.R_diagonal,
                            terminal=scenario.terminal, solver=backend)


def _loop_record(setup: SingleAgentSetup, name: str, runs: list[Any], cfg: BenchConfig,
                 phases: list[dict[str, list[float]]] | None,
                 flags: list[dict[str, list[bool]]] | None = None) -> dict[str, Any]:
    """The record of ``cfg.repeats`` runs of the same single-agent loop.

    Step statistics pool the repeats (first step of each excluded); when the repeats made the
    same iterations at every step (the same run), ``step_ms_min_of_repeats`` takes, step by
    step, the fastest of the repeats before the statistics (this removes the machine's noise).
    Cost, landing and iterations are those of the first run; ``cost_spread`` is the largest
    difference of the cost between repeats. ``flags`` (per repeat, ``cuts_resolved``) classify
    the tail (theta is fixed and there is no negotiation in this loop).
    """
    s = cfg.scenario
    run = runs[0]
    totals = [np.asarray(r.total_ms, dtype=float) for r in runs]
    rest = np.concatenate([t[1:] for t in totals])
    same = all(np.array_equal(np.asarray(r.iterations), np.asarray(run.iterations))
               for r in runs)
    least = np.min(np.stack([t[1:] for t in totals]), axis=0) if same else None
    costs = [closed_loop_cost(setup.model, r.states, r.inputs, setup.theta,
                              setup.spec.Q_diagonal, setup.spec.R_diagonal, s.dt) for r in runs]
    y = run.states @ setup.model.C.T
    final_error = float(np.linalg.norm(y[-1] - setup.theta))
    iters = np.asarray(run.iterations, dtype=float)
    if phases is not None:
        phase_ms = {p: step_stats(np.concatenate([np.asarray(ph[p])[1:] for ph in phases]))
                    ["median"] for p in phases[0]}
    else:
        phase_ms = {p: step_stats(np.concatenate([np.asarray(getattr(r, f"{p}_ms"))[1:]
                                                  for r in runs]))["median"]
                    for p in ("linearize", "solve")}
    record: dict[str, Any] = {
        "agent": setup.kind, "backend": name, "name": name, "loop": "single-agent",
        "steps": len(totals[0]), "repeats": len(runs),
        "first_step_ms": float(np.median([t[0] for t in totals])) if len(totals[0]) else None,
        "step_ms": step_stats(rest),
        "phases_ms": phase_ms,
        "iterations": {"median": float(np.median(iters)), "max": int(np.max(iters))},
        "deadline_misses": deadline_misses(rest, 1e3 * s.dt, cfg.budget_ms),
        "tail": pooled_tail(totals, flags),
        "closed_loop_cost": costs[0], "cost_spread": float(max(costs) - min(costs)),
        "landed": _reached(setup, y, s),
        "final_error_m": final_error, "success_steps": int(np.sum(run.success)),
        "speedup": {}, "cost_gap_pct": {},
        "_samples": rest.tolist(),
    }
    if least is not None:  # the repeats were the same run: the per-step minimum removes noise
        record["step_ms_min_of_repeats"] = step_stats(least)
        record["speedup_min_of_repeats"] = {}
    return record


def _reached(setup: SingleAgentSetup, y: FloatArray, s: Any) -> bool:
    """Whether the output ends on theta: within the platform half-size and landing tolerance."""
    d = np.abs(y[-1] - setup.theta)
    half = 0.5 * min(s.group_of(s.agents.index(setup.spec)).deck_size)
    return bool(np.all(d[:2] <= half) and d[2] <= s.landing_tolerance)


def _interleaved(controllers: dict[str, Any], setup: SingleAgentSetup, cfg: BenchConfig,
                 ) -> dict[str, tuple[list[Any], list[dict[str, list[float]]] | None,
                                  list[dict[str, list[bool]]] | None]]:
    """``cfg.repeats`` closed loops of every controller, each from a reset (a cold start).

    The repeats are interleaved (round r runs every controller once before round r + 1), so
    that a slow or fast spell of the machine falls on all of them alike and the speed-up ratios
    of one run compare the same conditions. Each loop is deterministic (``reset()`` restores
    the solver's workspace too), so the repeats differ by the machine's noise only.
    """
    runs: dict[str, list[Any]] = {name: [] for name in controllers}
    recorded: dict[str, list[dict[str, list[float]]]] = {name: [] for name in controllers}
    flags: dict[str, list[dict[str, list[bool]]]] = {name: [] for name in controllers}
    for _ in range(max(cfg.repeats, 1)):
        for name, ctrl in controllers.items():
            runs[name].append(closed_loop(ctrl, setup.model, setup.x0, setup.theta,
                                          steps=cfg.single_steps, dt=cfg.scenario.dt))
            if isinstance(ctrl, MPCLoopController):
                recorded[name].append({p: list(v) for p, v in ctrl.phases.items()})
                flags[name].append({"cuts_resolved": list(ctrl.cuts_resolved)})
    return {name: (runs[name], recorded[name] or None, flags[name] or None)
            for name in controllers}


def controller_slack_weight() -> float:
    """The terminal slack weight of our controller: ``MPCOptions``'s default."""
    return float(MPCOptions().slack_weight)


def ipopt_name(tol: float) -> str:
    """The record name of the IPOPT baseline at tolerance ``tol``."""
    return "ipopt_nmpc" if tol == IPOPT_TOLERANCES[0] else f"ipopt_nmpc_tol{tol:g}"


def ipopt_baselines(cfg: BenchConfig, setup: SingleAgentSetup,
                    tolerances: tuple[float, ...] = IPOPT_TOLERANCES,
                    ) -> dict[str, IpoptNMPC]:
    """The IPOPT NMPC at each tolerance, with our terminal ingredients and slack weight."""
    s = cfg.scenario
    ref = _mpc(s, setup, "osqp", round(s.horizon / s.dt))
    return {ipopt_name(tol): IpoptNMPC(
        setup.model, horizon=s.horizon, dt=s.dt, Q=setup.spec.Q_diagonal,
        R=setup.spec.R_diagonal, P=ref.P_terminal, alpha=ref.alpha_bar,
        slack_weight=controller_slack_weight(), terminal=s.terminal != "none",
        ipopt_options={"tol": tol}) for tol in tolerances}


def baseline_controllers(cfg: BenchConfig, setup: SingleAgentSetup,
                         ) -> dict[str, BaselineController]:
    """IPOPT NMPC (both tolerances) and qpmpc + DAQP for one vehicle.

    Both get the MPC's terminal ingredients (``P``, ``alpha_bar``); IPOPT our slack weight,
    qpmpc the terminal inner polytope (``terminal_sets.inner_polytope``) unless the scenario
    has no terminal constraint.
    """
    from terminal_sets import inner_polytope

    s = cfg.scenario
    ref = _mpc(s, setup, "osqp", round(s.horizon / s.dt))
    polytope = None
    if s.terminal != "none":
        poly = inner_polytope(ref.P_terminal)
        polytope = (poly.H, poly.h)
    out: dict[str, BaselineController] = dict(ipopt_baselines(cfg, setup))
    out["qpmpc_daqp"] = QpmpcLTV(setup.model, horizon=s.horizon, dt=s.dt,
                                 Q=setup.spec.Q_diagonal, R=setup.spec.R_diagonal,
                                 P=ref.P_terminal, solver="daqp", terminal_polytope=polytope,
                                 alpha=ref.alpha_bar)
    return out


def baseline_info(name: str, ctrl: Any) -> dict[str, Any]:
    """``family``, ``constraints`` and ``options`` of a baseline's record."""
    if isinstance(ctrl, IpoptNMPC):
        return {"family": "ipopt", "constraints": CONSTRAINTS["ipopt"],
                "options": {"tol": ctrl.ipopt_options.get("tol", 1e-8),
                            "slack_weight": ctrl.slack_weight}}
    if isinstance(ctrl, QpmpcLTV):
        constraints = CONSTRAINTS["qpmpc"]
        if ctrl.terminal_polytope is None:
            constraints = [c for c in constraints if "polytope" not in c] + [
                "no terminal set"]
        return {"family": "qpmpc", "constraints": constraints,
                "options": {"solver": ctrl.solver}}
    return {"family": name, "constraints": [], "options": {}}


def single_agent_records(cfg: BenchConfig, setup: SingleAgentSetup, *,
                         baselines: bool = False,
                         ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """Every backend (and, with ``baselines``, IPOPT and qpmpc) in the single-agent loop.

    Returns the backends' records and the baselines' records.
    """
    s = cfg.scenario
    N = round(s.horizon / s.dt)
    controllers: dict[str, Any] = {b: MPCLoopController(_mpc(s, setup, b, N))
                                   for b in cfg.backends}
    names = list(controllers)
    if baselines:
        controllers.update(baseline_controllers(cfg, setup))
    loops = _interleaved(controllers, setup, cfg)
    records: list[dict[str, Any]] = []
    base: list[dict[str, Any]] = []
    for name, (runs, phases, flags) in loops.items():
        record = _loop_record(setup, name, runs, cfg, phases, flags)
        if name in names:
            records.append(record)
            continue
        record.update(baseline_info(name, controllers[name]))
        statuses = np.concatenate([np.asarray(r.status) for r in runs])
        record["terminal_dropped_steps"] = int(np.sum(statuses == "solved_without_terminal"))
        base.append(record)
    return records, base


def scaling_rows(cfg: BenchConfig, setup: SingleAgentSetup) -> list[dict[str, Any]]:
    """Median step time of the single-agent loop for each horizon ``N``."""
    rows = []
    for backend in cfg.scaling_backends:
        if backend not in available_backends():
            continue
        for N in cfg.horizons:
            ctrl = MPCLoopController(_mpc(cfg.scenario, setup, backend, N))
            run = closed_loop(ctrl, setup.model, setup.x0, setup.theta,
                              steps=cfg.scaling_steps, dt=cfg.scenario.dt)
            stats = step_stats(run.total_ms[1:])
            rows.append({"N": N, "agent": setup.kind, "backend": backend,
                         "step_ms_median": stats["median"], "step_ms_p99": stats["p99"]})
    return rows


def compare(records: list[dict[str, Any]], baselines: list[dict[str, Any]]) -> None:
    """Fill ``speedup`` (baseline median / record median) and ``cost_gap_pct`` in place.

    The cost gap ``100 (J - J_baseline) / J_baseline`` is filled only for single-agent records,
    which ran the baselines' loop.
    """
    for r in records:
        for b in baselines:
            if b["agent"] != r["agent"]:
                continue
            med = r["step_ms"]["median"]
            r["speedup"][b["name"]] = b["step_ms"]["median"] / med if med > 0 else None
            if "step_ms_min_of_repeats" in r and "step_ms_min_of_repeats" in b:
                least = r["step_ms_min_of_repeats"]["median"]
                r["speedup_min_of_repeats"][b["name"]] = (
                    b["step_ms_min_of_repeats"]["median"] / least if least > 0 else None)
            if r["loop"] == "single-agent" and b["closed_loop_cost"] > 0:
                r["cost_gap_pct"][b["name"]] = (100.0 * (r["closed_loop_cost"]
                                                         - b["closed_loop_cost"])
                                                / b["closed_loop_cost"])
        r["speedup_quoted"] = quoted_speedups(r, baselines)


def quoted_speedups(record: dict[str, Any], baselines: list[dict[str, Any]],
                    ) -> dict[str, dict[str, Any]]:
    """Per baseline family, the speed-up over its fastest record (lowest median) for the agent.

    Returns
    -------
    dict
        ``{family: {"against": name, "ratio": baseline median / record median}}``.
    """
    out: dict[str, dict[str, Any]] = {}
    med = record["step_ms"]["median"]
    mine = [b for b in baselines if b["agent"] == record["agent"]]
    for family in dict.fromkeys(b.get("family", b["name"]) for b in mine):
        members = [b for b in mine if b.get("family", b["name"]) == family]
        fastest = min(members, key=lambda b: b["step_ms"]["median"])
        out[family] = {"against": fastest["name"],
                       "ratio": fastest["step_ms"]["median"] / med if med > 0 else None}
    return out


def warm_up(cfg: BenchConfig) -> None:
    """One short untimed run per backend: JIT compilation and the terminal-set cache."""
    from sim.runner import run_scenario

    short = cfg.scenario.replace(duration=min(cfg.scenario.duration,
                                              3 * cfg.scenario.dt))
    for backend in cfg.backends:
        run_scenario(short, solver=backend)


def run_bench(cfg: BenchConfig, *, log: Any = print) -> dict[str, Any]:
    """Run every measurement of ``cfg`` with BLAS and OpenMP pinned to ``cfg.threads``.

    Returns
    -------
    dict
        The JSON document (plus the raw samples, see :func:`public`); its machine block records
        the pinning (``machine["threads"]``: every thread pool, its threads before and under the
        limit).
    """
    from sim.bench.threads import pinned_threads, refresh

    load_before = _loadavg()
    with pinned_threads(cfg.threads) as pinning:
        doc = _run_bench(cfg, log)
        doc["machine"]["threads"] = refresh(pinning)
    doc["machine"]["loadavg"] = {"before": load_before, "after": _loadavg()}
    return doc


def _loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the platform has none)."""
    try:
        return [float(v) for v in os.getloadavg()]
    except (AttributeError, OSError):
        return None


def _scenario_file(scenario: Any, directory: Path) -> str:
    """The scenario written as TOML in ``directory`` (for the child processes)."""
    from sim.scenario import dumps

    path = directory / "scenario.toml"
    path.write_text(dumps(scenario))
    return str(path)


def _child_records(cfg: BenchConfig, records: list[dict[str, Any]], log: Any,
                   ) -> tuple[dict[str, Any], dict[str, Any]]:
    """The anchor and end-to-end records, each in child processes (BLAS pinned there too)."""
    import tempfile

    from sim.bench.anchor import anchor_record
    from sim.bench.end_to_end import end_to_end_record
    from sim.bench.threads import pinned_env

    env = pinned_env(cfg.threads)
    anchor: dict[str, Any] = {"skipped": True,
                              "reason": "not requested (--no-anchor or --no-baselines)"}
    e2e: dict[str, Any] = {"skipped": True, "reason": "not requested (--end-to-end-runs 0 "
                                                      "or --no-baselines)"}
    with tempfile.TemporaryDirectory(prefix="ltv-mpc-bench-") as tmp:
        path = _scenario_file(cfg.scenario, Path(tmp))
        if cfg.anchor:
            t0 = time.perf_counter()
            anchor = anchor_record(path, cfg.single_steps, env=env)
            log(f"anchor (TinyMPC, LTI): {time.perf_counter() - t0:.1f} s"
                + (f" (skipped: {anchor['reason']})" if anchor.get("skipped") else ""))
        ok, reason = baseline_available()
        if cfg.end_to_end_runs > 0 and not ok:
            e2e = {"skipped": True, "reason": reason}
        elif cfg.end_to_end_runs > 0:
            steps = max((r["steps"] for r in records if r["loop"] == "scenario"), default=0)
            t0 = time.perf_counter()
            try:
                e2e = {"skipped": False, **end_to_end_record(path, path, steps,
                                                             cfg.end_to_end_runs, env=env),
                       "scenario": cfg.scenario.name}
            except (RuntimeError, OSError) as exc:
                e2e = {"skipped": True, "reason": str(exc)}
            log(f"end to end ({cfg.end_to_end_runs} runs each): "
                f"{time.perf_counter() - t0:.1f} s")
    return anchor, e2e


def _run_bench(cfg: BenchConfig, log: Any) -> dict[str, Any]:
    s = cfg.scenario
    warm_up(cfg)
    records: list[dict[str, Any]] = []
    from sim.runner import run_scenario

    # the scenario's run, cfg.repeats times per backend, the repeats interleaved (every backend
    # once per round) so that a slow spell of the machine falls on all of them alike
    t0 = time.perf_counter()
    runs: dict[str, list[Any]] = {b: [] for b in cfg.backends}
    flags: dict[str, list[StepFlags]] = {b: [] for b in cfg.backends}
    for _ in range(max(cfg.repeats, 1)):
        for backend in cfg.backends:
            collector = StepFlags()
            runs[backend].append(run_scenario(s, solver=backend, on_step=collector))
            flags[backend].append(collector)
    for backend in cfg.backends:
        records += scenario_records(cfg, backend, runs[backend], flags[backend])
    log(f"scenario loops ({max(cfg.repeats, 1)} rounds): {time.perf_counter() - t0:.1f} s")
    setups = single_agent_setups(s)
    baselines: list[dict[str, Any]] = []
    note = None
    ok, reason = baseline_available()
    if not cfg.baselines:
        note = "baselines skipped (--no-baselines)"
    elif not ok:
        note = f"baselines skipped: {reason}"
    for setup in setups:
        with_baselines = note is None and (setup.model.role != "platform" or cfg.boat_baseline)
        t0 = time.perf_counter()
        mine, theirs = single_agent_records(cfg, setup, baselines=with_baselines)
        records += mine
        baselines += theirs
        log(f"single-agent loops {setup.kind:>10}: {time.perf_counter() - t0:.1f} s"
            + (" (baselines interleaved)" if with_baselines else ""))
    if note is not None:
        log(note)
    compare(records, baselines)
    scaling: list[dict[str, Any]] = []
    quads = [st for st in setups if st.model.role == "lander"] or setups[:1]
    for setup in quads:
        scaling += scaling_rows(cfg, setup)
    anchor, e2e = _child_records(cfg, records, log)
    startup: dict[str, Any] = {"skipped": True, "reason": "not requested (--no-baselines)"}
    if cfg.end_to_end_runs > 0:
        from sim.bench.startup import startup_record

        t0 = time.perf_counter()
        startup = startup_record(runs=cfg.end_to_end_runs)
        log(f"start-up (second process, warm caches): {time.perf_counter() - t0:.1f} s")
    return {
        "machine": machine_info(),
        "scenario": {"name": s.name, "dt": s.dt, "horizon": s.horizon,
                     "duration": s.duration, "terminal": s.terminal, "mode": s.mode,
                     "agents": [a.kind for a in s.agents]},
        "budget_ms": cfg.budget_ms, "period_ms": 1e3 * s.dt,
        "scenario_loop": {
            "repeats": max(cfg.repeats, 1),
            "note": ("the scenario's multi-agent run, `repeats` times per backend, the backends "
                     "interleaved; step statistics and deadline misses pool the repeats (first "
                     "step of each excluded); step_ms_min_of_repeats and speedup_min_of_repeats "
                     "use the per-step minimum when the repeats made the same iterations")},
        "single_agent_loop": {
            "steps": cfg.single_steps, "repeats": cfg.repeats,
            "theta": setups[0].theta.tolist() if setups else None,
            "note": ("single agent, fixed theta(t0), undisturbed RK4 plant, run `repeats` times "
                     "from a cold start, the repeats of all backends and baselines "
                     "interleaved; step statistics pool the repeats; speed-up and "
                     "cost-gap ratios are computed in this loop (speed-up is also given for "
                     "the scenario records, whose agent step includes the trigger, against "
                     "the same baseline medians); speedup_min_of_repeats uses the per-step "
                     "minimum over the repeats")},
        "baselines_note": note,
        "baselines": baselines, "records": records, "scaling": scaling,
        "anchor": anchor, "end_to_end": e2e, "startup": startup,
        "tail_note": ("tail: steps slower than threshold_ms (first step of each repeat "
                      "excluded), classified by what the step was doing: negotiating, "
                      "theta_moved (the OCP's theta changed, or the agent moved it), "
                      "cuts_resolved (Plan.terminal.resolves > 0); k lists the slow steps' "
                      "indices"),
        "ratio_note": ("speedup_quoted gives, per baseline family, the ratio against the "
                       "family's fastest record (IPOPT at tol 1e-8 or 1e-6); every baseline "
                       "record lists its constraints: qpmpc solves an easier QP than ours"),
    }


# -- output -----------------------------------------------------------------------------------
def public(doc: dict[str, Any]) -> dict[str, Any]:
    """The document without the raw per-step samples."""
    strip = ("baselines", "records")
    out = {k: v for k, v in doc.items() if k not in strip}
    for key in strip:
        out[key] = [{k: v for k, v in r.items() if not k.startswith("_")} for r in doc[key]]
    return out


def format_table(doc: dict[str, Any]) -> str:
    """The terminal table: records, baselines, scaling."""
    names = list(dict.fromkeys(b["name"] for b in doc["baselines"]))
    head = (f"{'loop':<12} {'agent':<10} {'backend':<15} {'med':>7} {'p90':>7} {'p99':>7} "
            f"{'max':>7} {'lin':>6} {'asm':>6} {'sol':>6} {'it':>4} {'>T':>3} "
            f"{'>B':>3} {'cost':>9} {'land':>5}")
    head += "".join(f" {'x' + n:>12}" for n in names)
    head += "".join(f" {'gap%' + n[:6]:>11}" for n in names)
    lines = [f"step times in ms (first step excluded); >T: misses of the {doc['period_ms']:g} "
             f"ms period, >B: of the {doc['budget_ms']:g} ms budget", head]
    for r in [*doc["records"], *doc["baselines"]]:
        st, ph = r["step_ms"], r["phases_ms"]
        misses = list(r["deadline_misses"].values())
        line = (f"{r['loop']:<12} {r['agent']:<10} {r['backend']:<15} {st['median']:7.2f} "
                f"{st['p90']:7.2f} {st['p99']:7.2f} {st['max']:7.2f} "
                f"{ph.get('linearize', float('nan')):6.2f} "
                f"{ph.get('assemble', float('nan')):6.2f} {ph.get('solve', float('nan')):6.2f} "
                f"{r['iterations']['median']:4.0f} {misses[0]:3d} {misses[1]:3d} "
                f"{r['closed_loop_cost']:9.2f} {r['landed']!s:>5}")
        line += "".join(f" {_num(r['speedup'].get(n)):>12}" for n in names)
        line += "".join(f" {_num(r['cost_gap_pct'].get(n)):>11}" for n in names)
        lines.append(line)
    fastest = [r for r in doc["records"]
               if r["loop"] == "single-agent" and r.get("speedup_min_of_repeats")]
    if fastest:
        lines.append("")
        lines.append(f"single-agent loop, {fastest[0]['repeats']} repeats: speed-up over each "
                     "baseline as the ratio of the pooled medians, and of the medians of the "
                     "per-step minimum over the repeats (the machine's noise removed)")
        for r in fastest:
            ratios = ", ".join(
                f"x{n} {_num(r['speedup'].get(n))} / {_num(r['speedup_min_of_repeats'].get(n))}"
                for n in names)
            lines.append(f"  {r['agent']:<10} {r['backend']:<15} {ratios}")
    if doc["scaling"]:
        lines.append("")
        lines.append(f"{'agent':<10} {'backend':<10} {'N':>4} {'median ms':>10}")
        lines += [f"{r['agent']:<10} {r['backend']:<10} {r['N']:4d} {r['step_ms_median']:10.2f}"
                  for r in doc["scaling"]]
    return "\n".join(lines)


def _num(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}"


def write_plots(doc: dict[str, Any], out_dir: Path) -> list[Path]:
    """PNG plots: step-time CDF per backend, N scaling, time per phase."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    scen = [r for r in doc["records"] if r["loop"] == "scenario"]
    agents = sorted({r["agent"] for r in scen})
    fig, axes = plt.subplots(1, max(len(agents), 1), figsize=(6 * max(len(agents), 1), 4),
                             squeeze=False)
    for ax, agent in zip(axes[0], agents, strict=False):
        for r in (r for r in scen if r["agent"] == agent):
            v = np.sort(np.asarray(r["_samples"], dtype=float))
            if v.size:
                ax.step(v, np.arange(1, v.size + 1) / v.size, where="post", label=r["backend"])
        ax.axvline(doc["budget_ms"], color="k", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set(xlabel="step time (ms)", ylabel="fraction of steps",
               title=f"{agent}: {doc['scenario']['name']} closed loop")
        ax.legend(fontsize=7)
    paths.append(_save(fig, out_dir / "step_time_cdf.png", plt))
    if doc["scaling"]:
        fig, ax = plt.subplots(figsize=(5, 4))
        for backend in sorted({r["backend"] for r in doc["scaling"]}):
            rows = [r for r in doc["scaling"] if r["backend"] == backend]
            ax.plot([r["N"] for r in rows], [r["step_ms_median"] for r in rows], "o-",
                    label=backend)
        ax.set(xlabel="horizon N (steps)", ylabel="median step time (ms)",
               title="scaling (single-agent quadcopter loop)")
        ax.legend()
        paths.append(_save(fig, out_dir / "scaling.png", plt))
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(scen)), 4))
    labels = [f"{r['agent'][:4]}/{r['backend']}" for r in scen]
    bottom = np.zeros(len(scen))
    for p in PHASES:
        vals = np.array([r["phases_ms"][p] for r in scen], dtype=float)
        vals = np.nan_to_num(vals)
        ax.bar(labels, vals, bottom=bottom, label=p)
        bottom += vals
    ax.set(ylabel="median time (ms)", title="time per phase (scenario loop)")
    ax.tick_params(axis="x", rotation=60, labelsize=7)
    ax.legend()
    paths.append(_save(fig, out_dir / "phases.png", plt))
    return paths


def _save(fig: Any, path: Path, plt: Any) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# -- command line -----------------------------------------------------------------------------
def _int_list(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas, got {text!r}") from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected positive integers, got {text!r}")
    return values


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=PROG, description="Timing benchmark of the closed loop.")
    p.add_argument("scenario", nargs="?", default="nominal",
                   help="built-in scenario name or TOML file (default nominal)")
    p.add_argument("--quick", action="store_true",
                   help="core backends and one qpsolvers backend, short loops, 2 end-to-end runs")
    p.add_argument("--json", metavar="FILE",
                   help="write the results as JSON ('-' for stdout: JSON only there, the "
                        "table and progress lines go to stderr)")
    p.add_argument("--out", type=Path, metavar="DIR", help="write PNG plots into DIR")
    p.add_argument("--backends", help="comma-separated backends (default: all installed)")
    p.add_argument("--horizons", type=_int_list,
                   help="comma-separated horizons N for the scaling (default 10,20,30,50,80)")
    p.add_argument("--duration", type=float, help="override the scenario duration, in s")
    p.add_argument("--no-baselines", action="store_true",
                   help="skip IPOPT and qpmpc, the TinyMPC anchor and the end-to-end record")
    p.add_argument("--repeats", type=int_at_least(1), default=None,
                   help="runs of each scenario and single-agent loop, interleaved and pooled "
                        "(default 3, 1 with --quick)")
    p.add_argument("--no-anchor", action="store_true",
                   help="skip the TinyMPC anchor record (LTI quadcopter, its own process)")
    p.add_argument("--end-to-end-runs", type=int_at_least(0), default=None,
                   help="timed process runs of `ltv-mpc simulate` and of the IPOPT loop, "
                        "interleaved (default 3, 2 with --quick; 0 skips the record)")
    return p


def config_from_args(args: argparse.Namespace) -> BenchConfig:
    """The :class:`BenchConfig` of parsed arguments.

    Raises
    ------
    ConfigError
        On an unknown backend.
    """
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    duration = args.duration if args.duration is not None else (
        min(scenario.duration, 5.0) if args.quick else None)
    if duration is not None:
        scenario = scenario.replace(duration=duration)
    if args.backends:
        backends = tuple(b.strip() for b in args.backends.split(",") if b.strip())
        unknown = [b for b in backends if b not in available_backends()]
        if unknown:
            raise ConfigError(f"--backends: got {', '.join(unknown)}, expected installed "
                              f"backends among {', '.join(available_backends())}")
    else:
        backends = default_backends(args.quick)
    horizons = args.horizons or (QUICK_HORIZONS if args.quick else DEFAULT_HORIZONS)
    return BenchConfig(scenario=scenario, backends=backends, horizons=horizons,
                       single_steps=15 if args.quick else 40,
                       scaling_steps=8 if args.quick else 25,
                       baselines=not args.no_baselines,
                       scaling_backends=("osqp",) if args.quick else ("osqp", "clarabel"),
                       repeats=args.repeats or (1 if args.quick else 3),
                       anchor=not (args.no_anchor or args.no_baselines),
                       end_to_end_runs=0 if args.no_baselines else (
                           args.end_to_end_runs if args.end_to_end_runs is not None
                           else (2 if args.quick else 3)))


@contextlib.contextmanager
def _stdout_for_json(enabled: bool) -> Iterator[TextIO]:
    """With ``enabled``, send everything written to stdout (fd 1) to stderr meanwhile.

    Yields a text stream on the original stdout, for the JSON alone: Python's prints and what
    C libraries write to the process's stdout (solver banners) land on stderr.
    """
    if not enabled:
        yield sys.stdout
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with os.fdopen(os.dup(saved), "w", encoding="utf-8") as json_out:
            yield json_out
            json_out.flush()
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def bench_command(argv: list[str]) -> int:
    """``ltv-mpc bench``: run the benchmark, print the table, write JSON and plots.

    With ``--json -`` the JSON document is the only thing on stdout; the table and the progress
    lines go to stderr.

    Returns
    -------
    int
        The exit code (0; argparse exits with 2 on bad arguments).
    """
    args = _parser().parse_args(argv)
    to_stdout = args.json == "-"
    cfg = config_from_args(args)
    with _stdout_for_json(to_stdout) as json_out:
        human = sys.stderr if to_stdout else sys.stdout

        def say(*parts: Any) -> None:
            print(*parts, file=human, flush=True)

        t0 = time.perf_counter()
        doc = run_bench(cfg, log=say)
        doc["wall_s"] = time.perf_counter() - t0
        say(format_table(doc))
        text = json.dumps(public(doc), indent=2, allow_nan=True) + "\n"
        if to_stdout:
            json_out.write(text)
        elif args.json is not None:
            path = Path(args.json)
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            say(f"wrote {path}")
        if args.out is not None:
            for plot in write_plots(doc, args.out):
                say(f"wrote {plot}")
        say(f"benchmark wall time {doc['wall_s']:.1f} s")
    return 0
