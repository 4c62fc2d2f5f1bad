"""Typed run records: :class:`RunLog` (one run) and :class:`AgentTrace` (one agent).

A run's per-step arrays are saved to ``trajectories.npz`` under string keys (``t``,
``kinds``, ``agent{i}_x``, ``agent{i}_timing_<phase>``, ``msg_theta``, ...; the writer is
:class:`sim.results.Trace`). Readers use these records instead of building the keys:
:meth:`RunLog.from_arrays` reads the dictionary of a saved or in-memory run,
:meth:`RunLog.to_arrays` gives back exactly the same keys, so files written before these
records existed load unchanged and files written after them are read by old code.

Notation: ``K`` steps recorded, ``M`` agents, ``N`` the horizon in steps, ``nx``, ``nu`` the
agent's state and input dimensions, ``n`` theta updates sent, ``w`` winds.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.errors import LtvMpcError

#: Timing phases recorded per agent and step (``agent{i}_timing_<phase>``, ms).
TIMING_KEYS = ("linearize", "assemble", "solve", "in_solver", "predict", "total", "trigger",
               "agent")

#: Per-agent, per-step fields of :class:`AgentTrace` saved as ``agent{i}_<name>`` (the
#: order of the writer, :class:`sim.results.Trace`).
STEP_FIELDS = ("x", "u", "theta", "alpha", "alpha_exceeds", "y_hat_T", "V_o", "triggered",
               "updated", "stop_met", "fallback", "warm_start_reset", "hard_satisfied",
               "terminal_miss", "status", "iterations", "prediction_gap", "disturbance")


class RunRecordError(LtvMpcError, ValueError):
    """The arrays of a run do not form a run record (a key missing, extra or misshapen)."""


def _abbrev(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _equal(a: np.ndarray, b: np.ndarray) -> bool:
    if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
        return False
    return bool(np.array_equal(a, b, equal_nan=a.dtype.kind in "fc"))


def _same_arrays(a: Mapping[str, np.ndarray], b: Mapping[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(_equal(np.asarray(a[k]), np.asarray(b[k])) for k in a)


def _check_rows(owner: str, name: str, value: np.ndarray, rows: int,
                ndim: int | None = None) -> None:
    if value.ndim == 0 or value.shape[0] != rows or (ndim is not None and value.ndim != ndim):
        want = f"{rows} rows" + ("" if ndim is None else f", {ndim}-D")
        raise RunRecordError(f"{owner}{name}: shape {value.shape}, expected {want}")


@dataclass(frozen=True, kw_only=True, eq=False)
class Timings:
    """Wall time of each phase of one agent's step, in milliseconds, shape (K,) each.

    A phase an agent did not report at a step is ``nan``.

    Attributes
    ----------
    linearize, assemble, solve, in_solver, predict, total
        The MPC's phases: linearization of the model along the previous plan, QP assembly,
        the backend's solve (``in_solver`` the time the solver itself reports), the
        nominal prediction, and their total.
    trigger
        The event-trigger check of Algorithm 1 (``V_o`` and ``alpha``).
    agent
        The whole agent step (MPC and trigger), the figure a deadline is compared with.
    """

    linearize: np.ndarray
    assemble: np.ndarray
    solve: np.ndarray
    in_solver: np.ndarray
    predict: np.ndarray
    total: np.ndarray
    trigger: np.ndarray
    agent: np.ndarray

    def phase(self, name: str) -> np.ndarray:
        """The times of phase ``name`` (one of :data:`TIMING_KEYS`), ms, shape (K,).

        Raises
        ------
        RunRecordError
            If ``name`` is not a phase.
        """
        if name not in TIMING_KEYS:
            raise RunRecordError(f"timing phase: got {_abbrev(name)}, expected one of "
                                 f"{', '.join(TIMING_KEYS)}")
        return np.asarray(getattr(self, name))

    def as_dict(self) -> dict[str, np.ndarray]:
        """``{phase: times}`` in the order of :data:`TIMING_KEYS`."""
        return {p: self.phase(p) for p in TIMING_KEYS}


@dataclass(frozen=True, kw_only=True, eq=False)
class AgentTrace:
    """One agent's record of a run.

    Attributes
    ----------
    index
        The agent's index in the scenario (``i`` of ``agent{i}_...``).
    kind
        The vehicle kind (``kinds[i]``), e.g. ``"quadcopter"``.
    x
        State at ``t_0 .. t_K``, shape (K + 1, nx); the last row is ``nan`` for a run stopped
        inside a plant step.
    u
        Input applied over each step, shape (K, nu).
    theta
        The rendezvous point used in the agent's OCP at each step, m, shape (K, 3).
    alpha
        Terminal-set level of the state at each step, shape (K,).
    alpha_bar
        The terminal set's level bound ``alpha_bar`` (a float).
    alpha_exceeds
        Whether ``alpha > alpha_bar`` at each step, bool, shape (K,).
    y_hat_T
        End of the nominal output prediction ``y_hat(t_k + T)``, m, shape (K, 3).
    V_o
        The rendezvous function ``V_o`` evaluated by this agent, m, shape (K,).
    triggered, updated, stop_met
        Per step (bool, shape (K,)): the event trigger fired, theta was updated, the
        negotiation's stop condition held.
    fallback, warm_start_reset
        Per step (bool, shape (K,)): the previous plan was shifted instead of a new solve, the
        solver's warm start was reset.
    hard_satisfied
        Per step (bool, shape (K,)): the terminal constraint held.
    terminal_miss
        Distance by which the terminal set was missed (0 when met), shape (K,).
    status
        The solver status per step (``"solved"``, ...), strings, shape (K,).
    iterations
        Solver iterations per step, integers, shape (K,).
    prediction_gap
        Gap between the nominal prediction and the QP's plan, shape (K,).
    disturbance
        Disturbance ``w(t_k)`` acting on the state derivative, shape (K, nx).
    timing
        Phase times per step, :class:`Timings` (ms).
    pred0_outputs
        The nominal output prediction made at ``t_0``, m, shape (N + 1, 3).
    """

    index: int
    kind: str
    x: np.ndarray
    u: np.ndarray
    theta: np.ndarray
    alpha: np.ndarray
    alpha_bar: float
    alpha_exceeds: np.ndarray
    y_hat_T: np.ndarray
    V_o: np.ndarray
    triggered: np.ndarray
    updated: np.ndarray
    stop_met: np.ndarray
    fallback: np.ndarray
    warm_start_reset: np.ndarray
    hard_satisfied: np.ndarray
    terminal_miss: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    prediction_gap: np.ndarray
    disturbance: np.ndarray
    timing: Timings
    pred0_outputs: np.ndarray

    def __post_init__(self) -> None:
        owner = f"agent{self.index}_"
        K = np.asarray(self.u).shape[0] if np.asarray(self.u).ndim else -1
        _check_rows(owner, "x", np.asarray(self.x), K + 1, 2)
        _check_rows(owner, "u", np.asarray(self.u), K, 2)
        for name in STEP_FIELDS[2:]:
            _check_rows(owner, name, np.asarray(getattr(self, name)), K)
        for phase in TIMING_KEYS:
            _check_rows(owner, f"timing_{phase}", self.timing.phase(phase), K, 1)
        if np.asarray(self.pred0_outputs).ndim != 2:
            raise RunRecordError(f"{owner}pred0_outputs: shape "
                                 f"{np.asarray(self.pred0_outputs).shape}, expected (N + 1, 3)")

    @property
    def steps(self) -> int:
        """Steps recorded, ``K``."""
        return int(np.asarray(self.u).shape[0])

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], index: int, kind: str) -> AgentTrace:
        """Agent ``index``'s record from the arrays of a run (keys ``agent{index}_...``).

        Raises
        ------
        RunRecordError
            If a key is missing, naming it.
        """
        p = f"agent{index}_"

        def get(name: str) -> np.ndarray:
            key = p + name
            if key not in arrays:
                raise RunRecordError(f"run arrays: key {key!r} missing (agent {index}, {kind})")
            return np.asarray(arrays[key])

        values: dict[str, Any] = {name: get(name) for name in STEP_FIELDS}
        timing = Timings(**{phase: get(f"timing_{phase}") for phase in TIMING_KEYS})
        return cls(index=index, kind=kind, alpha_bar=float(get("alpha_bar")), timing=timing,
                   pred0_outputs=get("pred0_outputs"), **values)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The ``agent{index}_...`` arrays, as :class:`sim.results.Trace` writes them."""
        p = f"agent{self.index}_"
        out = {p + name: np.asarray(getattr(self, name)) for name in STEP_FIELDS}
        out.update({f"{p}timing_{k}": v for k, v in self.timing.as_dict().items()})
        out[p + "alpha_bar"] = np.array(self.alpha_bar)
        out[p + "pred0_outputs"] = np.asarray(self.pred0_outputs)
        return out

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, AgentTrace):
            return NotImplemented
        return (self.index, self.kind) == (other.index, other.kind) and _same_arrays(
            self.to_arrays(), other.to_arrays())

    __hash__ = None  # type: ignore[assignment]


@dataclass(frozen=True, kw_only=True, eq=False)
class MessageLog:
    """The theta updates sent during a run (no resends, no acks), in order.

    Attributes
    ----------
    step
        Step at which each was sent, integers, shape (n,).
    sender
        Index of the sending agent, integers, shape (n,).
    t
        Time sent, s, shape (n,).
    theta
        The proposed rendezvous point, m, shape (n, 3).
    """

    step: np.ndarray
    sender: np.ndarray
    t: np.ndarray
    theta: np.ndarray

    def __post_init__(self) -> None:
        n = np.asarray(self.step).shape[0] if np.asarray(self.step).ndim else -1
        for name in ("sender", "t", "theta"):
            _check_rows("msg_", name, np.asarray(getattr(self, name)), n)

    def __len__(self) -> int:
        return int(np.asarray(self.step).shape[0])

    def from_agent(self, index: int) -> MessageLog:
        """The messages sent by agent ``index``."""
        mask = np.asarray(self.sender) == index
        return MessageLog(step=self.step[mask], sender=self.sender[mask], t=self.t[mask],
                          theta=self.theta[mask])


@dataclass(frozen=True, kw_only=True, eq=False)
class WindLog:
    """The scenario's wind windows.

    Attributes
    ----------
    agent
        Index of the agent each wind acts on, integers, shape (w,).
    start, stop
        The window, s, shape (w,) each.
    acceleration
        Constant acceleration over the window, m/s^2, shape (w, 3).
    """

    agent: np.ndarray
    start: np.ndarray
    stop: np.ndarray
    acceleration: np.ndarray

    def __post_init__(self) -> None:
        w = np.asarray(self.agent).shape[0] if np.asarray(self.agent).ndim else -1
        for name in ("start", "stop", "acceleration"):
            _check_rows("wind_", name, np.asarray(getattr(self, name)), w)

    def __len__(self) -> int:
        return int(np.asarray(self.agent).shape[0])


_MESSAGE_KEYS = {"step": "msg_step", "sender": "msg_sender", "t": "msg_t",
                 "theta": "msg_theta"}
_WIND_KEYS = {"agent": "wind_agent", "start": "wind_start", "stop": "wind_stop",
              "acceleration": "wind_acceleration"}


@dataclass(frozen=True, kw_only=True, eq=False)
class RunLog:
    """The per-step record of one run (``trajectories.npz``), read by name.

    Attributes
    ----------
    t
        Sampling times ``t_0 .. t_K``, s, shape (K + 1,).
    negotiating
        Whether the agents were negotiating theta at each step, bool, shape (K,).
    theta_disagreement
        Largest distance between two agents' theta copies after each step, m, shape (K,)
        (0 after the negotiation).
    messages
        The theta updates sent, :class:`MessageLog`.
    winds
        The wind windows, :class:`WindLog`.
    agents
        One :class:`AgentTrace` per agent, in scenario order.
    """

    t: np.ndarray
    negotiating: np.ndarray
    theta_disagreement: np.ndarray
    messages: MessageLog
    winds: WindLog
    agents: tuple[AgentTrace, ...]

    def __post_init__(self) -> None:
        K = np.asarray(self.t).shape[0] - 1 if np.asarray(self.t).ndim == 1 else -2
        if K < 0:
            raise RunRecordError(f"t: shape {np.asarray(self.t).shape}, expected (K + 1,)")
        _check_rows("", "negotiating", np.asarray(self.negotiating), K, 1)
        _check_rows("", "theta_disagreement", np.asarray(self.theta_disagreement), K, 1)
        for i, agent in enumerate(self.agents):
            if agent.index != i:
                raise RunRecordError(f"agents[{i}].index: got {agent.index}, expected {i}")
            _check_rows(f"agent{i}_", "u", np.asarray(agent.u), K)

    @property
    def steps(self) -> int:
        """Steps recorded, ``K``."""
        return int(np.asarray(self.t).shape[0]) - 1

    @property
    def kinds(self) -> tuple[str, ...]:
        """The agents' vehicle kinds, in order."""
        return tuple(a.kind for a in self.agents)

    def agent(self, index: int) -> AgentTrace:
        """Agent ``index``'s trace.

        Raises
        ------
        RunRecordError
            If there is no such agent.
        """
        if not 0 <= index < len(self.agents):
            raise RunRecordError(f"agent index: got {_abbrev(index)}, expected 0 .. "
                                 f"{len(self.agents) - 1}")
        return self.agents[index]

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> RunLog:
        """The record of a run from its arrays (``trajectories.npz`` or ``RunResult.arrays``).

        Raises
        ------
        RunRecordError
            If a key is missing or not part of a run record (the message names it), or an
            array has the wrong number of rows.
        """
        def get(key: str) -> np.ndarray:
            if key not in arrays:
                raise RunRecordError(f"run arrays: key {key!r} missing")
            return np.asarray(arrays[key])

        kinds = [str(k) for k in get("kinds")]
        agents = tuple(AgentTrace.from_arrays(arrays, i, kind) for i, kind in enumerate(kinds))
        log = cls(t=get("t"), negotiating=get("negotiating"),
                  theta_disagreement=get("theta_disagreement"),
                  messages=MessageLog(**{f: get(k) for f, k in _MESSAGE_KEYS.items()}),
                  winds=WindLog(**{f: get(k) for f, k in _WIND_KEYS.items()}), agents=agents)
        extra = sorted(set(arrays) - set(log.to_arrays()))
        if extra:
            raise RunRecordError(f"run arrays: unexpected key {extra[0]!r} (not part of a run "
                                 f"record of {len(kinds)} agents)")
        return log

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of ``trajectories.npz``: the keys :class:`sim.results.Trace` writes."""
        out: dict[str, np.ndarray] = {"t": np.asarray(self.t), "kinds": np.array(self.kinds),
                                      "negotiating": np.asarray(self.negotiating)}
        for agent in self.agents:
            out.update(agent.to_arrays())
        out.update({k: np.asarray(getattr(self.messages, f)) for f, k in _MESSAGE_KEYS.items()})
        out.update({k: np.asarray(getattr(self.winds, f)) for f, k in _WIND_KEYS.items()})
        out["theta_disagreement"] = np.asarray(self.theta_disagreement)
        return out

    @classmethod
    def load(cls, path: str | Path) -> RunLog:
        """Read ``trajectories.npz`` (a file, or a run directory holding it).

        Raises
        ------
        FileNotFoundError
            If there is no such file.
        RunRecordError
            If its arrays do not form a run record.
        """
        p = Path(path)
        if p.is_dir():
            p = p / "trajectories.npz"
        with np.load(p, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
        try:
            return cls.from_arrays(arrays)
        except RunRecordError as exc:
            raise RunRecordError(f"{p}: {exc}") from None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RunLog):
            return NotImplemented
        return _same_arrays(self.to_arrays(), other.to_arrays())

    __hash__ = None  # type: ignore[assignment]


__all__ = ["STEP_FIELDS", "TIMING_KEYS", "AgentTrace", "MessageLog", "RunLog", "RunRecordError",
           "Timings", "WindLog"]
