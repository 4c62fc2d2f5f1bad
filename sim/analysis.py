"""Small pure functions for notebooks: summary tables, theta-update counts, parameter sweeps."""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from sim.scenario import Scenario, WindSpec

#: Columns of :func:`summary_table`.
TABLE_COLUMNS = ("scenario", "terminal", "rendezvous", "rendezvous_time", "landed",
                 "landing_offset_xy", "theta_updates", "messages_sent", "messages_periodic",
                 "feasible_all_steps", "terminal_violated_steps")


def summary_table(summaries: Iterable[Mapping[str, Any]],
                  columns: Sequence[str] = TABLE_COLUMNS) -> list[dict[str, Any]]:
    """Rows of selected summary fields (a list of dicts, e.g. for ``pandas.DataFrame``)."""
    return [{c: s.get(c) for c in columns} for s in summaries]


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """A plain-text (Markdown) table of rows with the same keys."""
    if not rows:
        return ""
    keys = list(rows[0])

    def cell(v: Any) -> str:
        return f"{v:.3g}" if isinstance(v, float) else str(v)

    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(cell(r.get(k)) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def theta_update_counts(arrays: Mapping[str, np.ndarray]) -> dict[int, int]:
    """Theta updates (= messages) per sender index."""
    senders = np.asarray(arrays["msg_sender"], dtype=int)
    n = len(arrays["kinds"])
    return {i: int(np.sum(senders == i)) for i in range(n)}


def theta_history(arrays: Mapping[str, np.ndarray], agent: int = 0) -> tuple[np.ndarray,
                                                                             np.ndarray]:
    """``(t, theta)`` as held by ``agent`` at each step, shapes (K,), (K, 3)."""
    return np.asarray(arrays["t"][:-1]), np.asarray(arrays[f"agent{agent}_theta"])


def max_theta_excursion(arrays: Mapping[str, np.ndarray], theta0: Sequence[float]) -> float:
    """Largest ``||theta - theta(t0)||`` over the messages sent, in metres (0 without any)."""
    th = np.asarray(arrays["msg_theta"], dtype=float).reshape(-1, 3)
    if th.size == 0:
        return 0.0
    return float(np.max(np.linalg.norm(th - np.asarray(theta0, dtype=float), axis=1)))


def drift(arrays: Mapping[str, np.ndarray], reference: Mapping[str, np.ndarray],
          agent: int = 0) -> float:
    """Largest xy distance between an agent's path and a reference run's, same times (m)."""
    x = np.asarray(arrays[f"agent{agent}_x"])
    r = np.asarray(reference[f"agent{agent}_x"])
    n = min(len(x), len(r))
    return float(np.max(np.linalg.norm(x[:n, :2] - r[:n, :2], axis=1)))


def with_wind_strength(scenario: Scenario, strength: float, *, agent: int = 0,
                       axis: int = 1) -> Scenario:
    """The scenario with every wind on ``agent`` rescaled to ``strength`` m/s^2 along ``axis``.

    A scenario without a wind on ``agent`` gets one over 0.5-2.0 s (the paper's window).
    """
    acc = [0.0, 0.0, 0.0]
    acc[axis] = float(strength)
    winds = [w for w in scenario.winds if w.agent != agent]
    mine = [w for w in scenario.winds if w.agent == agent]
    if not mine:
        mine = [WindSpec(agent=agent, start=0.5, stop=2.0, acceleration=(0.0, 0.0, 0.0))]
    winds += [replace(w, acceleration=(acc[0], acc[1], acc[2])) for w in mine]
    return scenario.replace(winds=tuple(winds), name=f"{scenario.name}-w{strength:g}")


def sweep(scenario: Scenario, parameter: str, values: Iterable[Any],
          run: Callable[[Scenario], Any] | None = None) -> list[dict[str, Any]]:
    """Run ``scenario`` for each value of ``parameter`` and collect the summaries.

    ``parameter`` is a scenario field (``"eta"``, ``"epsilon"``, ``"terminal"``,
    ``"alpha_policy"``, ...) or ``"wind"`` (the strength of :func:`with_wind_strength`). ``run``
    maps a scenario to a :class:`sim.runner.RunResult` (default :func:`run_scenario`). Each row
    is the summary plus ``parameter`` and ``value``.
    """
    if run is None:
        from sim.runner import run_scenario

        run = run_scenario
    rows = []
    for value in values:
        case = (with_wind_strength(scenario, float(value)) if parameter == "wind"
                else scenario.replace(**{parameter: value}))
        summary = dict(run(case).summary)
        summary.update(parameter=parameter, value=value)
        rows.append(summary)
    return rows
