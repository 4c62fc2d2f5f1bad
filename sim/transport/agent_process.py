"""One agent of Algorithm 1 as its own process (``python -m sim.transport.agent_process``).

The process holds one :class:`sim.agent.Agent` (its MPC, its trigger, its copy of theta) and
runs :meth:`~sim.agent.Agent.step` on every state the plant publishes for it:

1. the theta messages received whose due step ``step + min_delay + delay_steps`` has come are
   the inbox (``min_delay`` is 0 in sequential mode, 1 in parallel mode, as in
   :mod:`sim.channel`);
2. each theta message in the outbox is put on ``ltv/<run>/<group>/theta``, unless the
   scenario's ``[network]`` loss drops it at the sender (a draw per message from a generator
   seeded with ``(network.seed, i)``); a dropped message still takes its sequence number;
3. the input is put on ``ltv/<run>/<agent>/input`` with the stopping flag and the number of
   theta messages put so far.

Lock-step (``realtime = false``): before step ``k`` the agent waits for every theta message
that the state's attachment says was put before ``t_k`` and, in sequential mode, for the inputs
of step ``k`` of the live agents with a lower index and the messages they put (Remark 2), so
that the run repeats the in-process simulation exactly. Realtime: the agent takes the newest
state, never waits for a message, and counts a step that ends after ``t0 + (k + 1) dt`` as a
deadline miss (states it had no time for are skipped and counted too).

When the liveliness token of another agent vanishes, the agent stops waiting for it; a lander
whose platform agent is gone ends its negotiation and holds ``safe_height`` above the deck at
its current rendezvous point's xy (it does not descend).
"""

from __future__ import annotations

import logging
import os
import queue
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.models.base import FloatArray
from sim.agent import Agent, Observation, make_model
from sim.channel import Message
from sim.collector import StepCollector
from sim.faults import inject_faults
from sim.rendezvous import ThetaSet, initial_theta
from sim.results import dumps_json
from sim.runner import _make_agent
from sim.scenario import Scenario, initial_state, load_scenario
from sim.transport.codec import (
    Keys,
    agent_name,
    decode_attachment,
    decode_point,
    decode_vector,
    encode_attachment,
    encode_point,
    encode_vector,
)
from sim.transport.lifeline import die_with_parent
from sim.transport.session import (
    FlyConfig,
    Presence,
    StartSignal,
    TransportError,
    import_zenoh,
    parent_alive,
    setup_logging,
    zenoh_config,
)

logger = logging.getLogger(__name__)


def warm_agent(s: Scenario, index: int) -> Agent:
    """Agent ``index`` of ``s`` as :func:`sim.runner.run_scenario` builds it, warmed up.

    One solve from the initial state compiles the kernels; :meth:`ltv_mpc.MPC.reset` then
    makes the controller give the same plans as a new one. Injected faults (``[faults]``) are
    installed after the warm-up so that it does not consume their draws.
    """
    models = [make_model(a.kind) for a in s.agents]
    theta_set = ThetaSet(platform_height=s.platform_height, box=s.theta_box)
    states = [initial_state(m, a) for m, a in zip(models, s.agents, strict=True)]
    theta0 = initial_theta([m.C @ x for m, x in zip(models, states, strict=True)],
                           [a.weight for a in s.agents], theta_set)
    agent = _make_agent(s.replace(faults=None), index, models[index], s.agents[index], theta0,
                        theta_set)
    agent.mpc.solve(states[index], theta0, alpha=agent.alpha)
    agent.mpc.reset()
    if s.faults is not None:
        inject_faults(agent.mpc, replace(s.faults, seed=s.faults.seed + index))
    return agent


@dataclass
class _Inbox:
    """What arrives from the other processes (written by zenoh's threads)."""

    cond: threading.Condition = field(default_factory=threading.Condition)
    states: queue.Queue[tuple[FloatArray, dict[str, Any], float]] = field(
        default_factory=queue.Queue)
    theta: list[Message] = field(default_factory=list)
    received: dict[int, int] = field(default_factory=dict)   # sender -> theta messages
    inputs: dict[tuple[int, int], int] = field(default_factory=dict)  # (step, agent) -> put
    latency_ms: list[float] = field(default_factory=list)
    ended: bool = False


class AgentProcess:
    """The agent's node: subscriptions, the step loop, the records."""

    def __init__(self, config: FlyConfig, scenario: Scenario, index: int) -> None:
        self.cfg, self.s, self.i = config, scenario, int(index)
        self.name = agent_name(index)
        self.keys = Keys(config.run)
        self.n = len(scenario.agents)
        self.models = [make_model(a.kind) for a in scenario.agents]
        self.min_delay = 0 if scenario.mode == "sequential" else 1
        platforms = [j for j, m in enumerate(self.models) if m.role == "platform"]
        self.platform = platforms[0] if platforms and self.models[index].role == "lander" \
            else None
        self.inbox = _Inbox()
        self.dead: dict[int, float] = {}
        self.rng = np.random.default_rng([scenario.network.seed, self.i])
        self.seq = 0
        self.put_count = 0
        self.lost = 0
        self.hold: FloatArray | None = None
        self.hold_reason: str | None = None
        self.parent = os.getppid()

    # -- zenoh callbacks (zenoh's threads) ---------------------------------------------------
    def _on_state(self, sample: Any) -> None:
        att = decode_attachment(sample.attachment.to_bytes() if sample.attachment else None)
        x = decode_vector(bytes(sample.payload.to_bytes()))
        self.inbox.states.put((x, att, time.time()))

    def _on_theta(self, sample: Any) -> None:
        att = decode_attachment(sample.attachment.to_bytes() if sample.attachment else None)
        sender = int(att["sender"])
        if sender == self.i:
            return
        theta = decode_point(bytes(sample.payload.to_bytes()))
        message = Message(sender=sender, t_sent=round(int(att["step"]) * self.s.dt, 9),
                          step=int(att["step"]), theta=theta)
        with self.inbox.cond:
            self.inbox.theta.append(message)
            self.inbox.received[sender] = self.inbox.received.get(sender, 0) + 1
            self.inbox.latency_ms.append(1e3 * (time.time() - float(att["stamp"])))
            self.inbox.cond.notify_all()

    def _on_input(self, sample: Any) -> None:
        att = decode_attachment(sample.attachment.to_bytes() if sample.attachment else None)
        with self.inbox.cond:
            self.inbox.inputs[(int(att["step"]), int(att["sender"]))] = int(att["published"])
            self.inbox.cond.notify_all()

    def _on_end(self, sample: Any) -> None:
        with self.inbox.cond:
            self.inbox.ended = True
            self.inbox.cond.notify_all()
        self.inbox.states.put((np.empty(0), {"end": True}, time.time()))

    def _on_presence(self, name: str, alive: bool) -> None:
        if alive:
            return
        if name == "plant":
            self._on_end(None)
            return
        if name.startswith("agent") and name[5:].isdigit():
            with self.inbox.cond:
                self.dead.setdefault(int(name[5:]), time.time())
                self.inbox.cond.notify_all()

    # -- the run -------------------------------------------------------------------------------
    def run(self) -> int:
        """Warm up, join the run, step until the plant ends it; returns the exit code."""
        agent = warm_agent(self.s, self.i)
        zenoh = import_zenoh()
        session = zenoh.open(zenoh_config(listen=self.cfg.listen, connect=self.cfg.connect))
        try:
            return self._run(session, agent)
        finally:
            session.close()

    def _run(self, session: Any, agent: Agent) -> int:
        k = self.keys
        subs = [session.declare_subscriber(k.state(self.i), self._on_state),
                session.declare_subscriber(k.theta(), self._on_theta),
                session.declare_subscriber(f"{k.prefix}/*/input", self._on_input),
                session.declare_subscriber(k.end, self._on_end)]
        start = StartSignal(session, k)
        presence = Presence(session, k, self._on_presence)
        pub_theta = session.declare_publisher(k.theta())
        pub_input = session.declare_publisher(k.input(self.i))
        token = session.liveliness().declare_token(k.alive(self.name))
        everyone = ["plant", *(agent_name(j) for j in range(self.n))]
        if not presence.wait_for(everyone, self.cfg.ready_timeout):
            raise TransportError(f"{self.name}: not every process joined "
                                 f"(alive: {sorted(presence.alive)})")
        session.put(k.ready(self.name), b"{}")
        t0 = start.wait(self.cfg.ready_timeout)
        logger.info("%s: started, t0 = %.3f", self.name, t0)
        records = (Path(self.cfg.out_dir) / f"{self.name}.jsonl").open("w", encoding="utf-8")
        stats: dict[str, Any] = {"deadline_misses": 0, "skipped_states": 0,
                                 "state_latency_ms": []}
        collector = StepCollector()  # the garbage collector after an input is out
        try:
            with collector:
                self._loop(agent, pub_theta, pub_input, t0, records, stats, collector)
        finally:
            stats["gc_between_steps"] = collector.summary()
            records.close()
            final = {"agent": self.i, "lost_at_sender": self.lost, "put": self.put_count,
                     "sequence": self.seq, "theta_latency_ms": self.inbox.latency_ms,
                     "hold_reason": self.hold_reason,
                     "dead_seen": {agent_name(j): t for j, t in self.dead.items()}, **stats}
            (Path(self.cfg.out_dir) / f"{self.name}.json").write_text(dumps_json(final),
                                                                      encoding="utf-8")
            del token, subs
        return 0

    def _next_state(self, stats: dict[str, Any]) -> tuple[FloatArray, dict[str, Any], float]:
        while True:
            try:
                item = self.inbox.states.get(timeout=1.0)
            except queue.Empty:
                if not parent_alive(self.parent):
                    raise TransportError(f"{self.name}: the launcher is gone") from None
                continue
            if self.cfg.realtime:
                while not item[1].get("end"):
                    try:
                        newer = self.inbox.states.get_nowait()
                    except queue.Empty:
                        break
                    stats["skipped_states"] += 1
                    stats["deadline_misses"] += 1
                    item = newer
            return item

    def _loop(self, agent: Agent, pub_theta: Any, pub_input: Any, t0: float, records: Any,
              stats: dict[str, Any], collector: StepCollector) -> None:
        s = self.s
        while True:
            x, att, t_received = self._next_state(stats)
            if att.get("end"):
                logger.info("%s: the plant ended the run", self.name)
                return
            step, t = int(att["step"]), float(att["t"])
            stats["state_latency_ms"].append(1e3 * (t_received - float(att["stamp"])))
            if not att["negotiating"] and agent.negotiating:
                agent.end_negotiation()
            target = None if att.get("target") is None else np.asarray(att["target"], float)
            target = self._platform_check(agent, target, t)
            if not self.cfg.realtime:
                self._wait_lock_step(step, att.get("published", {}))
            inbox = self._due(step)
            t_start = time.time()
            u, outbox = agent.step(Observation(step=step, t=t, x=x, landing_target=target),
                                   inbox)
            sent = [self._put_theta(pub_theta, m) for m in outbox]
            pub_input.put(encode_vector(u), attachment=encode_attachment({
                "sender": self.i, "seq": step, "step": step, "stamp": time.time(),
                "stop_met": bool(agent.last_report.stop_met) if agent.last_report else False,
                "published": self.put_count, "holding": self.hold is not None}))
            t_end = time.time()
            late = self.cfg.realtime and t_end > t0 + (step + 1) * s.dt
            stats["deadline_misses"] += int(late)
            records.write(dumps_json(self._record(agent, step, t, u, sent, late,
                                                  1e3 * (t_end - t_start))) + "\n")
            records.flush()
            collector.between_steps()

    def _platform_check(self, agent: Agent, target: FloatArray | None,
                        t: float) -> FloatArray | None:
        """A lander whose platform agent is gone holds ``safe_height`` above the deck."""
        if self.platform is None:
            return target
        if self.hold is None:
            with self.inbox.cond:
                gone = self.platform in self.dead
            if not gone:
                return target
            agent.end_negotiation()
            self.hold = np.array([agent.theta[0], agent.theta[1],
                                  self.s.platform_height + self.cfg.safe_height])
            self.hold_reason = (f"platform {agent_name(self.platform)} lost at t = {t:.2f} s: "
                                f"holding {self.cfg.safe_height:g} m above the deck")
            logger.warning("%s: %s", self.name, self.hold_reason)
        return self.hold

    def _wait_lock_step(self, step: int, published: dict[str, int]) -> None:
        """Wait for the messages and inputs that the in-process loop would have seen."""
        deadline = time.monotonic() + self.cfg.step_timeout
        need = {int(name[5:]): int(c) for name, c in published.items() if int(name[5:]) != self.i}
        ib = self.inbox
        with ib.cond:
            while True:
                if self.s.mode == "sequential":
                    for j in range(self.i):
                        if (step, j) in ib.inputs:
                            need[j] = max(need.get(j, 0), ib.inputs[(step, j)])
                    waiting = [j for j in range(self.i)
                               if (step, j) not in ib.inputs and j not in self.dead]
                else:
                    waiting = []
                waiting += [j for j, c in need.items()
                            if ib.received.get(j, 0) < c and j not in self.dead]
                if not waiting or ib.ended:
                    return
                left = deadline - time.monotonic()
                if left <= 0.0:
                    raise TransportError(f"{self.name}: step {step}: nothing from agents "
                                         f"{waiting} within {self.cfg.step_timeout:g} s")
                ib.cond.wait(min(left, 1.0))

    def _due(self, step: int) -> list[Message]:
        """The received theta messages due at ``step`` (removed from the buffer)."""
        delay = self.min_delay + self.s.network.delay_steps
        with self.inbox.cond:
            due = [m for m in self.inbox.theta if m.step + delay <= step]
            self.inbox.theta = [m for m in self.inbox.theta if m.step + delay > step]
        return sorted(due, key=lambda m: m.stamp)

    def _put_theta(self, pub: Any, message: Message) -> dict[str, Any]:
        seq = self.seq
        self.seq += 1
        loss = self.s.network.loss
        if loss > 0.0 and self.rng.random() < loss:
            self.lost += 1
            return {"seq": seq, "step": message.step, "theta": message.theta, "lost": True}
        pub.put(encode_point(message.theta), attachment=encode_attachment({
            "sender": self.i, "seq": seq, "step": message.step, "stamp": time.time()}))
        self.put_count += 1
        return {"seq": seq, "step": message.step, "theta": message.theta, "lost": False}

    def _record(self, agent: Agent, step: int, t: float, u: FloatArray,
                sent: list[dict[str, Any]], late: bool, wall_ms: float) -> dict[str, Any]:
        r = agent.last_report
        assert r is not None
        return {"k": step, "t": t, "u": u, "theta": r.theta, "theta_next": r.theta_next,
                "alpha": r.alpha, "V_o": r.V_o, "triggered": r.triggered, "updated": r.updated,
                "stop_met": r.stop_met, "status": r.plan.status.value,
                "fallback": r.plan.fallback, "messages": sent, "late": late,
                "step_ms": r.timing["agent"], "solve_ms": r.timing["solve"],
                "wall_ms": wall_ms, "hold": self.hold is not None}


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim.transport.agent_process FLY.json INDEX``."""
    args = list(sys.argv[1:] if argv is None else argv)
    die_with_parent()
    cfg = FlyConfig.load(args[0])
    index = int(args[1])
    setup_logging(cfg.out_dir, agent_name(index))
    try:
        return AgentProcess(cfg, load_scenario(cfg.scenario_file), index).run()
    except Exception:
        logger.exception("%s failed", agent_name(index))
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
