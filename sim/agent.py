"""An agent of Algorithm 1: its controller, its copy of theta, its alpha, and its step.

:meth:`Agent.step` is steps (a)-(d) of Algorithm 1 for one agent at one sampling time:

(a) apply the received theta messages, newest last (a message older than the theta the agent
    already holds, by ``(step, sender)``, is ignored: with delays this keeps the newest value);
(b) solve the OCP with the terminal set centred on ``x_bar = H_x theta`` of radius alpha_i;
(c) the rendezvous condition ``V_o <= epsilon`` on the end of the nonlinear rollout of the
    planned inputs; if violated, move theta by ``eta`` (eq. 13) and put a message in the outbox;
(d) the stopping condition ``||y_i(t_k) - theta|| <= epsilon``.

In (c) and (d) the output is compared with the point of theta the vehicle holds at rest,
``C H_x theta``: for a quadcopter theta itself, for a platform whose output lies on the water
(``y_z = 0``) theta's xy, so a deck raised to ``platform_height`` does not keep it triggering.

The agent applies the first planned input whether or not its stopping condition holds: Algorithm
1 ends for the *team* when every agent meets it at the same step (the runner then ends the
negotiation), and until then an agent that is already close keeps tracking theta rather than
switching its controller off. After the negotiation the quadcopter tracks the boat's measured
platform position (``Observation.landing_target``), which is sensing, not a message.

With ``resend = "ack"`` (off by default; see :mod:`sim.channel`) the agent also acknowledges
every theta message it receives and re-broadcasts its own newest version after ``resend_after``
steps without acknowledgements from every other agent. A failed QP is never an exception: the
plan is the controller's fallback, and the report says when the controller, after
``max_fallbacks`` consecutive fallbacks, forgot its warm start.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc import MPC, Model, Plan
from ltv_mpc.models.base import FloatArray
from ltv_mpc.models.registry import vehicle_class
from ltv_mpc.solvers import DEFAULT_SOLVER
from sim.channel import Message
from sim.rendezvous import ThetaSet, next_alpha, stopping_met, update_theta


def make_model(kind: str) -> Model:
    """The vehicle model of a registered kind (or ``"module:Class"``), default parameters."""
    return vehicle_class(kind)()


def build_controller(model: Model, *, horizon: float, dt: float, Q: ArrayLike, R: ArrayLike,
                     terminal: str = "ellipsoid", solver: str = DEFAULT_SOLVER,
                     solver_settings: Mapping[str, Any] | None = None,
                     options: Mapping[str, Any] | None = None) -> MPC:
    """The agent's MPC with the terminal ingredients of Lemma 1.

    The ingredients (``K``, ``P``, ``alpha_bar``) come from
    :func:`terminal_sets.compute_terminal_ingredients` (cached); this is the only place the
    simulator chooses them. ``options`` are fields of :class:`ltv_mpc.MPCOptions` (``None``:
    the defaults).
    """
    from terminal_sets import compute_terminal_ingredients

    ingredients = compute_terminal_ingredients(model, np.diag(np.asarray(Q, dtype=float)),
                                               np.diag(np.asarray(R, dtype=float)))
    return MPC(model, horizon=horizon, dt=dt, Q=Q, R=R, solver=solver, terminal=terminal,
               ingredients=ingredients, solver_settings=solver_settings, options=options)


@dataclass(frozen=True, kw_only=True)
class Observation:
    """What an agent measures at ``t_k``.

    Attributes
    ----------
    step
        Sampling index ``k``.
    t
        Time ``t_k``, in seconds.
    x
        Measured state, shape (nx,).
    landing_target
        After the negotiation, the quadcopter's reference: the boat's current platform
        position, shape (3,); ``None`` otherwise.
    hover_offset
        Height above theta the agent aims at, m (the descent guard's ``safe_height`` while a
        guarded lander hovers, see :mod:`sim.landing`); its trigger and stopping condition
        compare its output with that raised point.
    x_lower
        This step's lower state bounds for the MPC, shape (nx,), NaN = the model's; ``None``
        for the model's.
    pad_offset
        A lander's pad relative to its group's theta, in the world frame, shape (2,), m
        (its pad in the platform's body frame rotated by the platform's measured heading):
        the agent aims at theta plus this offset and compares its output with that point.
    """

    step: int
    t: float
    x: FloatArray
    landing_target: FloatArray | None = None
    hover_offset: float = 0.0
    x_lower: FloatArray | None = None
    pad_offset: FloatArray | None = None


@dataclass(frozen=True, kw_only=True)
class AgentReport:
    """What happened inside one :meth:`Agent.step`.

    Attributes
    ----------
    theta
        Rendezvous point used in the OCP (after the inbox), shape (3,).
    theta_next
        The agent's theta after the rendezvous check, shape (3,).
    alpha
        Terminal radius used in the OCP (P-norm).
    alpha_exceeds
        Whether ``alpha > alpha_bar`` (possible under the literal Lemma 2 policy).
    plan
        The MPC plan.
    V_o
        Rendezvous value ``||y_hat(t_k + T) - theta||^2``, m^2 (``nan`` after negotiation).
    triggered
        Whether ``V_o > epsilon``.
    updated
        Whether theta was moved (and a message sent).
    stop_met
        Whether ``||y(t_k) - theta|| <= epsilon``.
    messages_applied
        Received messages that changed theta.
    warm_start_reset
        Whether this step's fallback was the ``max_fallbacks``-th in a row, after which the
        controller forgets its warm start (primal, duals, cuts).
    timing
        Milliseconds: the plan's ``linearize, assemble, solve, predict, total`` plus ``trigger``
        (rendezvous check and update) and ``agent`` (the whole step).
    """

    theta: FloatArray
    theta_next: FloatArray
    alpha: float
    alpha_exceeds: bool
    plan: Plan
    V_o: float
    triggered: bool
    updated: bool
    stop_met: bool
    messages_applied: int
    timing: dict[str, float]
    warm_start_reset: bool = False


class Agent:
    """One vehicle running Algorithm 1.

    Parameters
    ----------
    index
        The agent's index (its sender id).
    mpc
        Its controller.
    theta
        Initial rendezvous point ``theta(t0)``, shape (3,).
    eta, epsilon
        Step size (m) and tolerance (m^2 for the rendezvous condition, m for stopping).
    theta_set
        Admissible rendezvous points.
    alpha_policy
        ``"lemma2"``, ``"capped"`` or ``"fixed"`` (see :func:`sim.rendezvous.next_alpha`).
    n_agents
        Number of agents in the team, indices ``0 .. n_agents - 1`` (who must acknowledge a
        version); ignored when ``peers`` is given.
    peers
        Indices of the other members of the agent's group (who must acknowledge a version);
        ``None`` for every agent of ``0 .. n_agents - 1`` but this one.
    resend, resend_after
        Agreement mechanism under loss: ``"none"`` (the paper's) or ``"ack"``, and the steps
        without full acknowledgement before a resend.
    """

    def __init__(self, index: int, mpc: MPC, theta: ArrayLike, *, eta: float, epsilon: float,
                 theta_set: ThetaSet, alpha_policy: str = "lemma2", n_agents: int = 1,
                 resend: str = "none", resend_after: int = 3,
                 peers: Sequence[int] | None = None) -> None:
        self.index = int(index)
        self.mpc = mpc
        self.model = mpc.model
        self.theta = np.asarray(theta, dtype=float).copy()
        self.eta = float(eta)
        self.epsilon = float(epsilon)
        self.theta_set = theta_set
        self.alpha_policy = alpha_policy
        self.alpha_bar = float(mpc.alpha_bar)
        #: ``I - C H_x``: the directions of theta the output does not follow at steady state
        #: (zero for a quadcopter; theta's height for a platform whose output lies on the water)
        self._unheld = np.eye(3) - self.model.C @ self.model.H_x
        self.alpha = self.alpha_bar
        self.negotiating = True
        self.stamp: tuple[int, int] = (-1, -1)
        self.last_report: AgentReport | None = None
        self.peers = (frozenset(int(p) for p in peers) - {self.index} if peers is not None
                      else frozenset(range(int(n_agents))) - {self.index})
        self.resend = resend
        self.resend_after = int(resend_after)
        self._unacked: set[int] = set()
        self._last_broadcast = -1
        self._acks_due: list[Message] = []

    @property
    def kind(self) -> str:
        """Model kind."""
        return self.model.kind

    def end_negotiation(self) -> None:
        """Rendezvous reached: no more theta updates or messages from this agent."""
        self.negotiating = False

    def resume_negotiation(self, theta: ArrayLike) -> None:
        """A go-around: negotiate again, from ``theta`` (shape (3,), the group's last)."""
        self._move_theta(np.asarray(theta, dtype=float))
        self.negotiating = True

    def rebroadcast(self, step: int, t: float) -> Message | None:
        """A re-broadcast of the theta held, with its version (``None`` for the initial theta):
        the agreement round when every agent stops but their copies of theta differ."""
        if not self.negotiating or self.stamp == (-1, -1):
            return None
        return Message(sender=self.index, t_sent=t, step=step,
                       theta=(float(self.theta[0]), float(self.theta[1]), float(self.theta[2])),
                       version=self.stamp, resend=True)

    def _move_theta(self, theta: FloatArray) -> None:
        delta = theta - self.theta
        if np.any(delta != 0.0):
            self.alpha = next_alpha(self.alpha_policy, self.alpha, self.alpha_bar,
                                    self.model.H_x, self.mpc.P_terminal, delta)
        self.theta = theta.copy()

    def receive(self, inbox: Sequence[Message]) -> int:
        """Step (a): apply the messages newer than the theta held; returns how many."""
        applied = 0
        if not self.negotiating:
            return 0
        for message in sorted(inbox, key=lambda m: m.stamp):
            if message.kind == "ack":
                if message.stamp == self.stamp:
                    self._unacked.discard(message.sender)
                continue
            if self.resend == "ack":
                self._acks_due.append(message)
            if message.stamp <= self.stamp:
                continue
            self._move_theta(message.theta_array())
            self.stamp = message.stamp
            self._unacked.clear()  # a newer version: its owner makes sure everyone has it
            applied += 1
        return applied

    def _agreement_messages(self, step: int, t: float) -> tuple[Message, ...]:
        """Acks of the messages received and a resend of the own newest version if due."""
        if self.resend != "ack" or not self.negotiating:
            self._acks_due.clear()
            return ()
        out = [Message(sender=self.index, t_sent=t, step=step, theta=m.theta, kind="ack",
                       version=m.stamp, recipient=m.sender) for m in self._acks_due]
        self._acks_due.clear()
        if (self._unacked and self.stamp[1] == self.index
                and step - self._last_broadcast >= self.resend_after):
            out.append(Message(sender=self.index, t_sent=t, step=step,
                               theta=(float(self.theta[0]), float(self.theta[1]),
                                      float(self.theta[2])),
                               version=self.stamp, resend=True))
            self._last_broadcast = step
        return tuple(out)

    def step(self, observation: Observation,
             inbox: Sequence[Message] = ()) -> tuple[FloatArray, tuple[Message, ...]]:
        """Steps (a)-(d) of Algorithm 1; returns the input to apply and the outbox.

        The details are kept in :attr:`last_report`.
        """
        t_start = time.perf_counter()
        applied = self.receive(inbox)
        if observation.landing_target is not None:
            self._move_theta(np.asarray(observation.landing_target, dtype=float))
        theta_k = self.theta.copy()
        alpha_k = self.alpha
        # the point of theta this vehicle can hold at rest (a platform has no height state)
        raised = np.array([0.0, 0.0, float(observation.hover_offset)])
        if observation.pad_offset is not None:
            raised[:2] = observation.pad_offset
        held = self.model.C @ (self.model.H_x @ (theta_k + raised))
        # what the output cannot reach of the aimed point (a platform's deck height above its
        # output plane): the trigger and the stopping condition compare y with C H_x theta
        unheld = self._unheld @ (theta_k + raised)
        if observation.x_lower is None:
            plan = self.mpc.solve(observation.x, held, alpha=alpha_k)
        else:
            plan = self.mpc.solve(observation.x, held, alpha=alpha_k,
                                  x_lower=observation.x_lower)
        t_trigger = time.perf_counter()
        outbox: tuple[Message, ...] = ()
        V_o = float("nan")
        triggered = updated = False
        if self.negotiating:
            upd = update_theta(theta_k, plan.nominal_outputs[-1] - raised + unheld,
                               eta=self.eta, epsilon=self.epsilon, theta_set=self.theta_set)
            V_o, triggered, updated = upd.V_o, upd.triggered, upd.updated
            if updated:
                self._move_theta(upd.theta)
                self.stamp = (observation.step, self.index)
                outbox = (Message(sender=self.index, t_sent=observation.t,
                                  step=observation.step,
                                  theta=(float(upd.theta[0]), float(upd.theta[1]),
                                         float(upd.theta[2]))),)
                self._unacked = set(self.peers)
                self._last_broadcast = observation.step
        outbox += self._agreement_messages(observation.step, observation.t)
        reset = plan.warm_start_reset
        trigger_ms = 1e3 * (time.perf_counter() - t_trigger)
        y = self.model.C @ observation.x
        stop = stopping_met(y - raised + unheld, theta_k, self.epsilon)
        timing = dict(plan.timing)
        timing["trigger"] = trigger_ms
        timing["agent"] = 1e3 * (time.perf_counter() - t_start)
        self.last_report = AgentReport(
            theta=theta_k, theta_next=self.theta.copy(), alpha=alpha_k,
            alpha_exceeds=alpha_k > self.alpha_bar * (1 + 1e-12), plan=plan, V_o=V_o,
            triggered=triggered, updated=updated, stop_met=stop, messages_applied=applied,
            timing=timing, warm_start_reset=reset)
        return plan.first_input.copy(), outbox


