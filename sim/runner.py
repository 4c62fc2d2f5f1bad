"""The closed loop of Algorithm 1: agents, channel, plants, landing, summary.

Each sampling step ``t_k = k dt``:

1. after its group's negotiation, each lander's reference is its platform's measured deck
   position (its pad offset, rotated by the platform's heading, added by the agent);
2. the agents run steps (a)-(d) of Algorithm 1 (:meth:`sim.agent.Agent.step`):

   - ``mode = "sequential"`` (Remark 2, default): agents in index order; a message sent by agent
     ``i`` at ``t_k`` reaches the agents ``j > i`` before they solve at ``t_k`` and the agents
     ``j < i`` at ``t_{k+1}``;
   - ``mode = "parallel"``: every agent solves with its theta at ``t_k``; the messages sent at
     ``t_k`` are delivered at ``t_{k+1}`` and applied in ascending ``(step, sender)`` order, a
     message older than the agent's own update being ignored, so after a step in which several
     agents updated every agent holds the highest-index sender's theta;

3. each group (:attr:`sim.scenario.Scenario.groups`, :class:`sim.fleet.GroupRun`: a platform
   or a static pad with its landers) reaches rendezvous when every member meets its stopping
   condition at the same step and they agree (every copy of theta within
   :data:`sim.landing.AGREEMENT_TOLERANCE` of the others); its negotiation then ends (no more
   updates or messages). When every member stops but the copies differ (an update was lost),
   the members holding the newest version broadcast it again (a resend,
   :meth:`sim.agent.Agent.rebroadcast`) and the negotiation goes on. A broadcast reaches only
   the sender's group, and groups are independent;
4. each plant integrates over ``[t_k, t_{k+1})`` under its input and disturbance;
5. touchdown: the first sample at which a lander's height is within ``landing_tolerance`` of
   its deck plane; it is classified by :func:`sim.landing.classify_touchdown`:
   ``off_platform`` unless its xy lies on its group's deck (a rectangle ``deck_size`` centred
   on the platform, rotated by the platform's heading ``x[heading_index]``, if it has one, or
   the static pad), ``hard_landing`` if it sinks faster than ``max_touchdown_speed``, else
   ``landed``. Roles, positions and headings come from the models (``role``, ``C``,
   ``heading_index``), never from their kind. The run ends when every lander has touched
   down, or at ``duration``.

With ``[landing] mode = "guarded"`` (default) each lander has a :class:`sim.landing.
LanderGuard`: before step 2 it checks whether the pad is captured (as measured, and as
predicted from the lander's last plan and the pad's measured velocity), a lander descending
with its pad outside the capture radius goes around (its group negotiates again, every member
from the group's last agreed theta), and the guard gives the lander's hover offset and state bounds
for the step.

The periodic baseline (every agent broadcasts theta and its predicted outputs every step) is
counted per group over that group's negotiation steps, and summed.
"""

from __future__ import annotations

import dataclasses
import datetime
import logging
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.errors import bad_value
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.solvers.base import SolveStatus
from sim import results
from sim.agent import Agent, AgentReport, Observation, build_controller
from sim.channel import Channel, Message, PeriodicBaseline
from sim.collector import StepCollector
from sim.disturbances import AgentDisturbance, Gust, Term, Wind
from sim.faults import inject_faults
from sim.fleet import GroupDeck, GroupRun, group_initial_theta, group_theta_set
from sim.landing import classify_touchdown, vertical_speed
from sim.plant import plant_step
from sim.records import RunLog
from sim.rendezvous import ThetaSet, on_platform
from sim.scenario import AgentSpec, Scenario, dumps, initial_state

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class StepInfo:
    """Passed to ``on_step`` after every step."""

    k: int
    t: float
    steps_total: int
    negotiating: bool
    reports: tuple[AgentReport, ...]
    messages: tuple[Message, ...]


@dataclass(frozen=True, kw_only=True)
class RunResult:
    """The outcome of :func:`run_scenario`.

    Attributes
    ----------
    scenario
        The scenario as run (solver and terminal overrides applied).
    summary
        The summary (also ``summary.json``).
    arrays
        The arrays of :class:`sim.results.Trace` (also ``trajectories.npz``); :attr:`log` is
        their typed view, a :class:`sim.records.RunLog`.
    messages
        Every message sent, in order.
    out_dir
        Where the outputs were written, or ``None``.
    """

    scenario: Scenario
    summary: dict[str, Any]
    arrays: dict[str, np.ndarray]
    messages: tuple[Message, ...]
    out_dir: Path | None

    @cached_property
    def log(self) -> RunLog:
        """The arrays as a :class:`sim.records.RunLog` (built on first use)."""
        return RunLog.from_arrays(self.arrays)


def build_disturbances(scenario: Scenario, models: list[Model]) -> list[AgentDisturbance]:
    """Each agent's disturbance from the scenario's winds and gusts."""
    terms: list[list[Term]] = [[] for _ in models]
    for w in scenario.winds:
        terms[w.agent].append(Wind(start=w.start, stop=w.stop, acceleration=w.acceleration))
    for g in scenario.gusts:
        terms[g.agent].append(Gust(start=g.start, stop=g.stop, std=g.std, tau=g.tau,
                                   seed=g.seed))
    return [AgentDisturbance(m.disturbance_channels, m.nx, tuple(t)) for m, t in zip(models, terms,
                                                                      strict=True)]


def constraint_violation(model: Model, X: FloatArray, U: FloatArray) -> float:
    """Largest violation of the state and input constraints along a trajectory (their units)."""
    worst = 0.0
    if len(X):
        worst = max(worst, float(np.max(np.maximum(X - model.x_upper, model.x_lower - X))))
        for c in model.norm_constraints:
            worst = max(worst, float(np.max(np.linalg.norm(X[:, list(c.indices)], axis=1)
                                            - c.bound)))
    if len(U):
        worst = max(worst, float(np.max(np.maximum(U - model.u_upper, model.u_lower - U))))
    return max(worst, 0.0)


def constraint_excess(model: Model, X: FloatArray, U: FloatArray) -> dict[str, float]:
    """Largest excess over each bound of ``model`` along a recorded trajectory, by name.

    One entry per bounded state component (``state_names``), per input (``input_names``) and
    per norm constraint (its ``name``), in the bound's unit; 0 where the bound held. ``X`` has
    shape (K + 1, nx), ``U`` shape (K, nu).
    """
    excess: dict[str, float] = {}
    for names, values, lower, upper in ((model.state_names, X, model.x_lower, model.x_upper),
                                        (model.input_names, U, model.u_lower, model.u_upper)):
        for i, name in enumerate(names):
            if len(values) and (np.isfinite(lower[i]) or np.isfinite(upper[i])):
                column = np.asarray(values)[:, i]
                excess[name] = max(float(np.max(np.maximum(column - upper[i],
                                                           lower[i] - column))), 0.0)
    for c in model.norm_constraints:
        if len(X):
            norms = np.linalg.norm(np.asarray(X)[:, list(c.indices)], axis=1)
            excess[c.name] = max(float(np.max(norms - c.bound)), 0.0)
    return excess


def default_out_dir(name: str) -> Path:
    """``runs/<name>-<timestamp>/``."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{name}-{stamp}"


def run_scenario(scenario: Scenario, *, solver: str | None = None, terminal: str | None = None,
                 out_dir: str | Path | None = None, progress: bool = False,
                 on_step: Callable[[StepInfo], None] | None = None,
                 solver_settings: Mapping[str, Any] | None = None,
                 settings_by_kind: Mapping[str, Mapping[str, Any]] | None = None,
                 on_phase: Callable[[str], None] | None = None) -> RunResult:
    """Run Algorithm 1 in closed loop.

    Parameters
    ----------
    scenario
        What to run.
    solver, terminal
        Overrides of the scenario's solver and terminal mode.
    out_dir
        Directory to write ``scenario.toml``, ``steps.jsonl`` (as the run goes),
        ``trajectories.npz`` and ``summary.json`` into; ``None`` writes nothing. Every file is
        written inside it under a fixed name. Nothing is written (and the directory is not
        created) before the controllers are set up, so a run stopped during set-up leaves
        nothing behind; from then on ``summary.json`` is a running summary with the process
        id and a heartbeat (:func:`sim.results.running_summary`) until the final one.
    progress
        Show a tqdm progress bar on stderr when it is a terminal (silent otherwise, and when
        tqdm is not installed).
    on_step
        Called with a :class:`StepInfo` after every step.
    solver_settings
        Backend settings for every agent's MPC (e.g. OSQP's), overriding its defaults (for
        each vehicle the backend's defaults for that vehicle, ``Model.solver_settings``, see
        :func:`ltv_mpc.solvers.make_backend`).
    settings_by_kind
        Backend settings per vehicle kind (``{"boat": {...}}``), applied over
        ``solver_settings`` to the agents of that kind only. Neither is part of the scenario
        (``scenario.toml`` does not carry them): ``summary.json`` records each agent's
        effective settings under ``agents[i]["solver_settings"]``.
    on_phase
        Called with a short description when a phase starts: the set-up of the controllers
        (where numba compiles on first use), then the closed loop.

    Returns
    -------
    RunResult

    Raises
    ------
    SimulationError
        If a plant state becomes non-finite. As for any exception (``KeyboardInterrupt``
        included), the completed steps are on disk in ``steps.jsonl`` and ``summary.json`` and
        ``trajectories.npz`` are written with ``"complete": false`` and the reason before the
        exception propagates. An exception with a ``signal_name`` attribute (the command
        line's SIGINT and SIGTERM) is recorded as ``"interrupted by SIGTERM"``.
    """
    changes = {k: v for k, v in (("solver", solver), ("terminal", terminal)) if v is not None}
    if changes:
        scenario = scenario.replace(**changes)
    s = scenario
    if on_phase is not None:
        on_phase("setting up the controllers (compiles on first use)")
    models = [a.model() for a in s.agents]
    states = [initial_state(m, a) for m, a in zip(models, s.agents, strict=True)]
    groups = [GroupRun(g, s, models, group_initial_theta(s, g, models, states))
              for g in s.groups]
    group_of = {i: g for g in groups for i in g.members}
    by_kind = dict(settings_by_kind or {})
    kinds = sorted({m.kind for m in models})
    for kind, settings in by_kind.items():
        if kind not in kinds:
            raise bad_value("settings_by_kind", kind,
                            f"one of the scenario's vehicle kinds ({', '.join(kinds)})")
        if not isinstance(settings, Mapping):
            raise bad_value(f"settings_by_kind[{kind!r}]", settings,
                            "a mapping of solver settings")
    if solver_settings is not None and not isinstance(solver_settings, Mapping):
        raise bad_value("solver_settings", solver_settings, "a mapping of solver settings")
    agents = [_make_agent(s, i, m, a, group_of[i].theta0,
                          group_theta_set(s, group_of[i].group),
                          {**(solver_settings or {}), **by_kind.get(m.kind, {})})
              for i, (m, a) in enumerate(zip(models, s.agents, strict=True))]
    channel = Channel(len(agents), s.network, groups=[g.members for g in groups])
    loop = _Loop(s, models, agents, states, groups, channel)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / "scenario.toml").write_text(dumps(s), encoding="utf-8")
        loop.heartbeat = _Heartbeat(out / "summary.json", s.name, loop.n_steps)
        loop.heartbeat.beat(0)
        loop.writer = results.StepWriter(out / "steps.jsonl")
    bar = None
    collector = StepCollector()  # the garbage collector between the steps, not inside them
    try:
        if on_phase is not None:
            on_phase(f"running up to {loop.n_steps} steps of {s.dt:g} s (fewer if the "
                     "landings end the run)")
        bar = _progress_bar(loop.n_steps, s.name) if progress else None
        with collector:
            loop.run(on_step, bar, collector)
    except BaseException as exc:
        loop.close(bar)
        reason = _reason(exc)
        summary, arrays = loop.finish(incomplete_reason=reason)
        if out is not None:
            _save(out, arrays, summary)
        # the caller gets the exception (the command line says it in one line): info only
        logger.info("%s: run stopped at step %d: %s", s.name, loop.k, reason)
        raise
    loop.close(bar)
    summary, arrays = loop.finish(incomplete_reason=None if loop.n_steps else (
        f"no steps: duration {s.duration:g} s is shorter than dt = {s.dt:g} s"))
    summary["gc_between_steps"] = collector.summary()
    if out is not None:
        _save(out, arrays, summary)
    return RunResult(scenario=s, summary=summary, arrays=arrays,
                     messages=tuple(loop.channel.log), out_dir=out)


def _reason(exc: BaseException) -> str:
    """``incomplete_reason`` of a run stopped by ``exc``."""
    signal_name = getattr(exc, "signal_name", None)
    if signal_name is not None:
        return f"interrupted by {signal_name}"
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


class _Heartbeat:
    """Rewrites the running summary at most every :attr:`interval` seconds."""

    interval = 2.0

    def __init__(self, path: Path, name: str, steps_total: int) -> None:
        self.path, self.name, self.steps_total = path, name, steps_total
        self.started = time.time()
        self.last = -float("inf")

    def beat(self, steps: int) -> None:
        now = time.monotonic()
        if now - self.last >= self.interval:
            self.last = now
            results.write_summary(self.path, results.running_summary(
                self.name, steps=steps, steps_total=self.steps_total, started=self.started))


def _make_agent(s: Scenario, i: int, model: Model, spec: AgentSpec, theta0: FloatArray,
                theta_set: ThetaSet, solver_settings: Mapping[str, Any] | None = None) -> Agent:
    mpc = build_controller(model, horizon=s.horizon, dt=s.dt, Q=spec.Q_diagonal,
                           R=spec.R_diagonal, terminal=s.terminal, solver=s.solver,
                           solver_settings=solver_settings,
                           options=None if s.time_budget_ms is None
                           else {"time_budget_ms": s.time_budget_ms})
    if s.faults is not None:
        inject_faults(mpc, replace(s.faults, seed=s.faults.seed + i))
    return Agent(i, mpc, theta0, eta=s.eta, epsilon=s.epsilon, theta_set=theta_set,
                 alpha_policy=s.alpha_policy, peers=s.group_of(i).members,
                 resend=s.network.resend, resend_after=s.network.resend_after)


def _save(out: Path, arrays: dict[str, np.ndarray], summary: dict[str, Any]) -> None:
    results.save_arrays(out / "trajectories.npz", arrays)
    results.write_summary(out / "summary.json", summary)




class _Loop:
    """State of one closed-loop run, so that an interrupted run can still be summarized."""

    def __init__(self, s: Scenario, models: list[Model], agents: list[Agent],
                 states: list[FloatArray], groups: list[GroupRun], channel: Channel) -> None:
        self.s, self.models, self.agents, self.states = s, models, agents, states
        self.groups, self.channel = groups, channel
        self.group_of = {i: g for g in groups for i in g.members}
        self.disturbances = build_disturbances(s, models)
        self.min_delay = 0 if s.mode == "sequential" else 1
        self.landers = [i for i, m in enumerate(models) if m.role == "lander"]
        self.n_steps = round(s.duration / s.dt)
        self.writer: results.StepWriter | None = None
        self.heartbeat: _Heartbeat | None = None
        self.trace = results.Trace([m.kind for m in models])
        self.touchdown: dict[str, Any] | None = None
        self.touchdowns: dict[int, dict[str, Any]] = {}
        self.inputs: list[FloatArray] = [np.zeros(m.nu) for m in models]
        self.min_height_outside = {q: float("inf") for q in self.landers}
        self.min_separation = float("inf")
        self.soft_steps = [0] * len(agents)  # plans of the soft QP (broken state bounds)
        self._track(self.states)
        self.disagreement: list[float] = []
        self.k = 0
        self.stepped = False  # whether the plants of step k have been integrated

    @property
    def negotiating(self) -> bool:
        """Whether some group still negotiates."""
        return any(g.negotiating for g in self.groups)

    def run(self, on_step: Callable[[StepInfo], None] | None, bar: Any,
            collector: StepCollector | None = None) -> None:
        """Steps 0, 1, ... until every lander has touched down or the end of the scenario;
        ``collector`` collects garbage between two steps."""
        s = self.s
        for k in range(self.n_steps):
            self.k, self.stepped = k, False
            self.step(k, round(k * s.dt, 9), on_step)
            if collector is not None:
                collector.between_steps()
            if bar is not None:
                bar.update(1)
            if self.heartbeat is not None:
                self.heartbeat.beat(k + 1)
            t_next = round((k + 1) * s.dt, 9)
            self._track(self.states)
            for q in self.landers:
                if q in self.touchdowns:
                    continue
                g = self.group_of[q]
                td = lander_touchdown(s, g, self.models, self.states, q, t_next,
                                      self.inputs[q], g.rendezvous_k is not None)
                if td is not None:
                    self.touchdowns[q] = td
                    if self.touchdown is None:
                        self.touchdown = td
            if self.landers and all(q in self.touchdowns for q in self.landers):
                break

    def _track(self, states: list[FloatArray]) -> None:
        """Minimum height above the water outside the capture radius, and lander separation."""
        ys = {q: self.models[q].C @ states[q] for q in self.landers}
        for q, y in ys.items():
            if q in self.touchdowns:
                continue
            g = self.group_of[q]
            if np.linalg.norm(y[:2] - g.pad_xy(q, states)) > self.s.landing.capture_radius:
                self.min_height_outside[q] = min(self.min_height_outside[q],
                                                 float(y[2]) - g.surface(states))
        qs = list(ys)
        for i, a in enumerate(qs):
            for b in qs[i + 1:]:
                self.min_separation = min(self.min_separation,
                                          float(np.linalg.norm(ys[a] - ys[b])))

    def step(self, k: int, t: float, on_step: Callable[[StepInfo], None] | None) -> None:
        """One sampling step: guards, agents, each group's rendezvous check, records, plants."""
        s, agents = self.s, self.agents
        offsets: dict[int, float] = {}
        bounds: dict[int, FloatArray] = {}
        targets: dict[int, FloatArray] = {}
        pads: dict[int, FloatArray] = {}
        for g in self.groups:
            go_arounds = len(g.go_around_times)
            o, b = g.guard_step(self.states, agents, t)
            if len(g.go_around_times) > go_arounds:
                logger.info("%s: go-around in group %s at t = %g s", s.name, g.group.name, t)
            offsets.update(o)
            bounds.update(b)
            target = g.landing_target(self.states)
            _, heading = g.deck(self.states)
            for q in g.landers:
                if target is not None:
                    targets[q] = target
                offset = g.pad_offset(q, heading)
                if offset is not None:
                    pads[q] = offset
        step_negotiating = self.negotiating
        sent, reports, inputs = _agents_step(agents, self.channel, self.states, k, t, targets,
                                             s.mode, self.min_delay, offsets, bounds, pads)
        self.inputs = inputs
        for i, report in enumerate(reports):
            self.soft_steps[i] += int(report.plan.soft)
        for g in self.groups:
            g.after_agents(k, t, agents, reports, self.channel, self.min_delay, sent)
        self.disagreement.append(max(g.disagreement[-1] for g in self.groups))
        w_k = [d(np.array([t]))[0] for d in self.disturbances]
        self.trace.add(t, step_negotiating, self.states, inputs, reports, w_k)
        if self.writer is not None:
            self.writer.write(results.step_record(k, t, step_negotiating, self.states, inputs,
                                                  reports, sent))
        self.states = [plant_step(m, x, u, t, s.dt, d, substeps=s.substeps,
                                  integrator=s.integrator)
                       for m, x, u, d in zip(self.models, self.states, inputs,
                                             self.disturbances, strict=True)]
        self.stepped = True
        if on_step is not None:
            on_step(StepInfo(k=k, t=t, steps_total=self.n_steps, negotiating=step_negotiating,
                             reports=tuple(reports), messages=tuple(sent)))

    def close(self, bar: Any) -> None:
        """Close the step file and the progress bar."""
        if self.writer is not None:
            self.writer.close()
        if bar is not None:
            bar.close()

    def finish(self, incomplete_reason: str | None = None) -> tuple[dict[str, Any],
                                                                    dict[str, np.ndarray]]:
        """Summary and arrays of the steps recorded so far."""
        s, agents = self.s, self.agents
        steps = self.trace.steps
        final_states = list(self.states)
        if steps > self.k and not self.stepped:
            # the failure came after step k was recorded, inside the plant step: x(t_{k+1})
            # is unknown
            final_states = [np.full(m.nx, np.nan) for m in self.models]
        final_t = round(steps * s.dt, 9)
        thetas = [g.final_theta(agents) for g in self.groups]
        winds = [(w.agent, w.start, w.stop, np.asarray(w.acceleration)) for w in s.winds]
        updates = [m for m in self.channel.log if m.is_update]
        arrays = self.trace.arrays(final_t, final_states, updates, winds,
                                   [a.alpha_bar for a in agents])
        arrays["theta_disagreement"] = np.array(self.disagreement[:steps], dtype=float)
        baselines = [PeriodicBaseline(n_agents=len(g.members),
                                      horizon_steps=agents[g.members[0]].mpc.N,
                                      steps=g.negotiation_steps) for g in self.groups]
        rendezvous = [g.rendezvous_k for g in self.groups]
        first = self.groups[0]
        summary = summarize(s, arrays, self.models, agents, self.channel, baselines,
                            first.theta0, thetas[0],
                            None if None in rendezvous else max(r for r in rendezvous
                                                                if r is not None),
                            self.touchdown, incomplete_reason=incomplete_reason)
        if "agents" in summary:  # a run with steps
            summary["groups"] = [g.record(s.names, self.channel.log, th)
                                 for g, th in zip(self.groups, thetas, strict=True)]
            summary["theta_path_length"] = float(sum(r["theta_path_length"]
                                                     for r in summary["groups"]))
            for i, row in enumerate(summary["agents"]):
                row["name"], row["group"] = s.names[i], self.group_of[i].group.name
                row["soft_steps"] = self.soft_steps[i]
            summary.update(self.landing_summary())
            summary["failure_reason"] = failure_reason(summary)
        return summary, arrays

    def landing_summary(self) -> dict[str, Any]:
        """The ``[landing]`` table, each lander's outcome, and the run's landing figures.

        ``landers[j]``: ``agent`` (its index), ``name``, ``group``, ``outcome`` (one of
        :data:`sim.landing.OUTCOMES`), ``reason``, ``touchdown_time`` (s), ``touchdown_speed``
        (sink rate, m/s), ``pad_offset_xy`` (m, horizontal distance to its pad at touchdown),
        ``go_arounds`` and ``min_height_outside_capture_m`` (lowest height above the water,
        the platform's output plane, at a sample where the lander was farther than the capture
        radius from its pad; null if never). ``outcome`` at the top level is the first
        lander's; ``landed`` is true when every lander landed; ``touchdowns_off_platform``
        counts the landers that touched down off a deck; ``min_lander_separation_m`` is null
        with one lander.
        """
        cfg = self.s.landing
        rows: list[dict[str, Any]] = []
        for q in self.landers:
            td = self.touchdowns.get(q)
            g = self.group_of[q]
            guard = g.guards.get(q)
            go_arounds = guard.go_arounds if guard is not None else 0
            outcome, reason = lander_outcome(td, g.rendezvous_k is not None, go_arounds,
                                             cfg.max_touchdown_speed)
            low = self.min_height_outside[q]
            rows.append({
                "agent": q, "name": self.s.names[q], "group": g.group.name,
                "kind": self.models[q].kind, "outcome": outcome, "reason": reason,
                "touchdown_time": None if td is None else td["time"],
                "touchdown_speed": None if td is None else td["speed"],
                "pad_offset_xy": None if td is None else td["offset_xy"],
                "go_arounds": go_arounds,
                "min_height_outside_capture_m": low if np.isfinite(low) else None,
            })
        return {
            "landing": dataclasses.asdict(cfg),
            "landed": bool(rows) and all(r["outcome"] == "landed" for r in rows),
            "landers_landed": int(sum(r["outcome"] == "landed" for r in rows)),
            "outcome": rows[0]["outcome"] if rows else None,
            "touchdown_speed": rows[0]["touchdown_speed"] if rows else None,
            "go_arounds": int(sum(r["go_arounds"] for r in rows)),
            "go_around_times": sorted(t for g in self.groups for t in g.go_around_times),
            "landers": rows,
            "touchdowns_off_platform": int(sum(r["outcome"] == "off_platform" for r in rows)),
            "min_lander_separation_m": (self.min_separation if np.isfinite(self.min_separation)
                                        else None),
        }


def _agents_step(agents: list[Agent], channel: Channel, states: list[FloatArray], k: int,
                 t: float, targets: Mapping[int, FloatArray], mode: str, min_delay: int,
                 offsets: Mapping[int, float] | None = None,
                 bounds: Mapping[int, FloatArray] | None = None,
                 pads: Mapping[int, FloatArray] | None = None,
                 ) -> tuple[list[Message], list[AgentReport], list[FloatArray]]:
    sent: list[Message] = []
    inputs: list[FloatArray] = []
    reports: list[AgentReport] = []
    inboxes = ([channel.deliver(i, k) for i in range(len(agents))] if mode == "parallel"
               else None)
    for i, agent in enumerate(agents):
        inbox = inboxes[i] if inboxes is not None else channel.deliver(i, k)
        obs = Observation(step=k, t=t, x=states[i], landing_target=targets.get(i),
                          hover_offset=(offsets or {}).get(i, 0.0),
                          x_lower=(bounds or {}).get(i), pad_offset=(pads or {}).get(i))
        u, outbox = agent.step(obs, inbox)
        for message in outbox:
            channel.send(message, min_delay=min_delay)
            sent.append(message)
        assert agent.last_report is not None
        reports.append(agent.last_report)
        inputs.append(u)
    return sent, reports, inputs


def _touchdown(s: Scenario, models: list[Model], states: list[FloatArray],
               t: float) -> dict[str, Any] | None:
    """The first lander within ``landing_tolerance`` of its deck plane (see
    :func:`lander_touchdown`; the sink rate at zero input, ``after_rendezvous`` false)."""
    for g in s.groups:
        deck = GroupDeck(g, s, models)
        for q in g.landers:
            td = lander_touchdown(s, deck, models, states, q, t, np.zeros(models[q].nu), False)
            if td is not None:
                return td
    return None


def lander_touchdown(s: Scenario, group: GroupDeck, models: list[Model],
                     states: list[FloatArray], q: int, t: float, u: FloatArray,
                     after_rendezvous: bool) -> dict[str, Any] | None:
    """Lander ``q``'s touchdown if it is within ``landing_tolerance`` of its group's deck plane:
    where, how fast (``speed``, the sink rate under its last input, m/s) and its outcome.

    ``offset_xy`` is the horizontal distance to its pad; the deck is its group's (a rectangle
    ``deck_size`` centred on the platform, rotated by its heading, or a static pad).
    """
    yq = models[q].C @ states[q]
    if yq[2] - group.group.deck_height > s.landing_tolerance:
        return None
    speed = -vertical_speed(models[q], states[q], u)
    centre, heading = group.deck(states)
    pad = group.pad_xy(q, states)
    offset = float(np.linalg.norm(yq[:2] - pad))
    from_centre = float(np.linalg.norm(yq[:2] - centre[:2]))
    on_deck = on_platform(yq[:2], centre[:2], heading, group.group.deck_size)
    outcome = classify_touchdown(on_deck=on_deck, speed=speed, config=s.landing)
    return {"time": t, "agent": q, "landed": outcome == "landed", "offset_xy": offset,
            "centre_offset_xy": from_centre,
            "lander_xy": yq[:2].tolist(), "platform_xy": centre[:2].tolist(),
            "pad_xy": pad.tolist(), "speed": speed, "outcome": outcome,
            "after_rendezvous": after_rendezvous}


def lander_outcome(td: dict[str, Any] | None, rendezvous: bool, go_arounds: int,
                   max_speed: float) -> tuple[str, str]:
    """A lander's ``outcome`` and its ``reason`` in words."""
    if td is None:
        why = ("rendezvous but no touchdown within the duration" if rendezvous
               else "no rendezvous within the duration")
        if go_arounds:
            why += f" ({go_arounds} go-around{'s' if go_arounds > 1 else ''})"
        return "airborne", why
    when = "after" if td["after_rendezvous"] else "before"
    if td["outcome"] == "off_platform":
        offset = td.get("centre_offset_xy", td["offset_xy"])
        where = "" if offset is None else f" {offset:.2f} m from the deck's centre"
        return "off_platform", f"touched down off the deck{where}, {when} rendezvous"
    if td["outcome"] == "hard_landing":
        return "hard_landing", (f"touched down at {td['speed']:.2f} m/s, faster than "
                                f"max_touchdown_speed = {max_speed:g} m/s")
    return "landed", f"on the deck at {td['speed']:.2f} m/s, {when} rendezvous"


def _stats(values: np.ndarray) -> dict[str, float]:
    v = values[np.isfinite(values)]
    if v.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)),
            "max": float(np.max(v))}


def failure_reason(summary: dict[str, Any]) -> str | None:
    """Why a run did not land, in words (``None`` when it landed)."""
    if summary.get("landed"):
        return None
    if not summary.get("complete", True):
        return f"incomplete: {summary.get('incomplete_reason')}"
    landers = summary.get("landers") or []
    if len(landers) > 1:
        return "; ".join(f"{r['name']} {r['outcome'].replace('_', ' ')}: {r['reason']}"
                         for r in landers if r["outcome"] != "landed")
    if summary.get("outcome") == "hard_landing":
        return f"hard landing: {summary['landers'][0]['reason']}"
    if summary.get("touchdown"):
        if not summary.get("rendezvous"):
            return (f"touched down off the platform before rendezvous (offset "
                    f"{summary['landing_offset_xy']:.2f} m)")
        return f"touched down off the platform (offset {summary['landing_offset_xy']:.2f} m)"
    if not summary.get("rendezvous"):
        return "no rendezvous within the duration"
    return "rendezvous but no touchdown within the duration"


def summarize(s: Scenario, arrays: dict[str, np.ndarray], models: list[Model],
              agents: list[Agent], channel: Channel,
              baseline: PeriodicBaseline | Sequence[PeriodicBaseline],
              theta0: FloatArray, theta_final: FloatArray, rendezvous_k: int | None,
              touchdown: dict[str, Any] | None, *,
              incomplete_reason: str | None = None) -> dict[str, Any]:
    """The run summary written to ``summary.json``.

    ``step_ms`` is the wall time of all agents' Algorithm-1 work in one step (the sum of their
    ``agent`` timings) over the steps after the first; ``first_step_ms`` is the cold start.
    ``complete`` is false when the run was stopped by an exception (``incomplete_reason``);
    ``failure_reason`` says why a run did not land. ``messages_sent`` counts every message,
    the agreement mechanism's resends and acks included (also counted apart).
    ``theta_disagreement_max`` is the largest distance between two agents' copies of theta at
    the end of a negotiation step, ``disagreement_steps`` the steps where it exceeded 1 mm, and
    ``theta_disagreement_final`` the distance when the negotiation ended (at rendezvous, or at
    the last step without one), so it never exceeds the maximum: after rendezvous the
    quadcopter's theta follows the platform, which is not a disagreement.
    ``agents[i]["deadline_misses"]`` counts the steps after the first whose Algorithm-1 work
    (``step_ms``) took longer than the sampling period ``dt`` (see
    :func:`deadline_warnings`) or whose solves the scenario's ``time_budget_ms`` cut (status
    ``time_limit``, the fallback applied; these alone are ``agents[i]["budget_cuts"]``).
    ``agents[i]["constraint_excess"]`` is the largest excess of each state and input bound over
    the run on the plant (its unit; disturbed runs included), ``constraint_excess_max`` the
    largest of all; the run loop adds ``agents[i]["soft_steps"]`` (plans made by the soft QP
    of broken state bounds), ``name`` and ``group``.
    ``rendezvous_time`` is null exactly when ``rendezvous`` is false. A run without a single
    step is never complete (``incomplete_reason`` says why).
    """
    if len(arrays["t"]) <= 1:
        reason = incomplete_reason or "no steps run"
        return {"scenario": s.name, "complete": False, "incomplete_reason": reason,
                "dt": s.dt, "steps": 0, "landed": False, "rendezvous": False,
                "rendezvous_time": None, "touchdown": False, "touchdown_time": None,
                "landing_offset_xy": None, "failure_reason": f"incomplete: {reason}"}
    baselines = [baseline] if isinstance(baseline, PeriodicBaseline) else list(baseline)
    periodic = sum(b.messages for b in baselines)
    log = RunLog.from_arrays(arrays)
    K = log.steps
    disagreement = log.theta_disagreement
    negotiated = disagreement[log.negotiating[:len(disagreement)]]
    dt_ms = 1e3 * s.dt
    usable = all(bool(np.all(np.isin(a.status, ("solved", "solved_inaccurate"))))
                 for a in log.agents)
    fallback = int(sum(np.sum(a.fallback) for a in log.agents))
    terminal_violated = int(sum(np.sum(~a.hard_satisfied) for a in log.agents))
    step_ms = np.sum([a.timing.agent for a in log.agents], axis=0)
    violation = max(constraint_violation(m, a.x, a.u)
                    for m, a in zip(models, log.agents, strict=True))
    messages = channel.counters.sent
    agent_rows = []
    for m, agent, a in zip(models, agents, log.agents, strict=True):
        cut = a.status == SolveStatus.TIME_LIMIT.value
        agent_rows.append({
            "kind": m.kind, "final_output": (m.C @ a.x[-1]).tolist(),
            "solver_settings": _settings_record(agent.mpc.backend),
            "alpha_bar": agent.alpha_bar, "alpha_final": float(a.alpha[-1]),
            "alpha_max": float(np.max(a.alpha)),
            "alpha_exceeds_steps": int(np.sum(a.alpha_exceeds)),
            "theta_updates": int(np.sum(a.updated)),
            "fallback_steps": int(np.sum(a.fallback)),
            "warm_start_resets": int(np.sum(a.warm_start_reset)),
            "terminal_violated_steps": int(np.sum(~a.hard_satisfied)),
            "max_terminal_miss": float(np.max(a.terminal_miss)),
            "constraint_excess": constraint_excess(m, a.x, a.u),
            "step_ms": _stats(a.timing.agent[1:]),
            "deadline_misses": int(np.sum((a.timing.agent[1:] > dt_ms) | cut[1:])),
            "budget_cuts": int(np.sum(cut[1:])),
            "solve_ms": _stats(a.timing.solve[1:]),
            "trigger_ms": _stats(a.timing.trigger[1:]),
        })
    msg_theta = log.messages.theta
    path_length = float(np.sum(np.linalg.norm(np.diff(np.vstack([theta0, msg_theta]), axis=0),
                                              axis=1))) if len(msg_theta) else 0.0
    c = channel.counters
    summary = {
        "scenario": s.name,
        "complete": incomplete_reason is None, "incomplete_reason": incomplete_reason,
        "terminal": s.terminal, "solver": s.solver, "mode": s.mode, "dt": s.dt,
        "time_budget_ms": s.time_budget_ms,
        "alpha_policy": s.alpha_policy,
        "rendezvous": rendezvous_k is not None,
        "rendezvous_time": None if rendezvous_k is None else round(rendezvous_k * s.dt, 9),
        "touchdown": touchdown is not None,
        "touchdown_time": None if touchdown is None else touchdown["time"],
        "landed": bool(touchdown is not None and touchdown["landed"]),
        "landing_offset_xy": None if touchdown is None else touchdown["offset_xy"],
        "steps": K,
        "negotiation_steps": max(b.steps for b in baselines),
        "theta_initial": theta0.tolist(),
        "theta_final": np.asarray(theta_final).tolist(),
        "theta_displacement": float(np.linalg.norm(np.asarray(theta_final) - theta0)),
        "theta_path_length": path_length,
        "theta_updates": len(msg_theta),
        "messages_sent": messages,
        "messages_updates": c.updates, "messages_resent": c.resent, "messages_acks": c.acks,
        "messages_lost": c.lost, "messages_duplicated": c.duplicated,
        "network": dataclasses.asdict(s.network),
        "theta_disagreement_max": float(np.max(disagreement)) if len(disagreement) else 0.0,
        "disagreement_steps": int(np.sum(disagreement > 1e-3)),
        "theta_disagreement_final": float(negotiated[-1]) if len(negotiated) else 0.0,
        "messages_periodic": periodic,
        "message_ratio": messages / periodic if periodic else None,
        "floats_sent": channel.counters.floats_sent,
        "floats_periodic": sum(b.floats for b in baselines),
        "feasible_all_steps": bool(usable and fallback == 0),
        "terminal_violated_steps": terminal_violated,
        "fallback_steps": fallback,
        "warm_start_resets": int(sum(r["warm_start_resets"] for r in agent_rows)),
        "solver_faults": None if s.faults is None else dataclasses.asdict(s.faults),
        "max_constraint_violation": violation,
        "constraint_excess_max": max((v for row in agent_rows
                                      for v in row["constraint_excess"].values()), default=0.0),
        "step_ms": _stats(step_ms[1:]),
        "first_step_ms": float(step_ms[0]) if len(step_ms) else None,
        "agents": agent_rows,
    }
    summary["failure_reason"] = failure_reason(summary)
    return summary


def deadline_warnings(summary: Mapping[str, Any]) -> list[str]:
    """One line per agent whose median step (``step_ms``) exceeds the sampling period: such a
    controller could not run in real time at this ``dt``."""
    dt = summary.get("dt")
    lines = []
    for i, row in enumerate(summary.get("agents", [])):
        median = row.get("step_ms", {}).get("median")
        if dt is None or median is None or not median > 1e3 * dt:
            continue
        lines.append(f"agent {i} ({row.get('kind')}): median step {median:.0f} ms exceeds the "
                     f"sampling period dt = {1e3 * dt:.0f} ms ({row.get('deadline_misses')} of "
                     f"{summary.get('steps', 0) - 1} steps missed the deadline; solver "
                     f"{summary.get('solver')})")
    return lines


def _settings_record(backend: Any) -> dict[str, Any] | None:
    """The backend's effective settings as JSON values: numpy scalars as Python numbers, any
    other non-JSON value as its ``repr``; ``None`` for a backend that does not expose them."""
    settings = getattr(backend, "settings", None)
    if not isinstance(settings, Mapping):
        return None
    plain = (bool, int, float, str, type(None))

    def value(v: Any) -> Any:
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, Mapping):  # a nested mapping (osqp_ipm's interior-point settings)
            return {str(k): value(x) for k, x in v.items()}
        return v if isinstance(v, plain) else repr(v)

    return {str(k): value(v) for k, v in settings.items()}


def _progress_bar(total: int, name: str) -> Any:
    if not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional: no bar without it
        return None
    return tqdm(total=total, desc=name, unit="step", leave=False, file=sys.stderr)
