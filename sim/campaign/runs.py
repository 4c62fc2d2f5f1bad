"""One run of a campaign as a row, and the loop that sends runs to an executor and stores rows.

:func:`run_row` runs one :class:`RunItem` and never raises: an error becomes the row's
``reason``. :func:`execute` sends items through an :class:`~sim.campaign.executors.Executor`,
writes each row to a :class:`~sim.campaign.store.RunStore` the moment it arrives and reports
progress through a callback.

Timing columns (not reproducible, unlike every other column): ``elapsed_s`` is the run's wall
time in its worker (building the controllers, the loop, the summary), ``steps_s`` the wall
time of its sampling steps (the agents' MPC and triggering, the channel, the plant
integration and the records; measured between the ``on_step`` callbacks, plus the agents'
time in the first step), ``mpc_s`` the agents' Algorithm-1 time alone, ``finished_at`` the
Unix time at which the run ended and ``worker`` the host and process that ran it.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim.scenario import Scenario

#: Columns of every run row and their types, in order.
ROW_COLUMNS: dict[str, str] = {
    "run": "int64", "seed": "int64", "landed": "bool", "reason": "string", "complete": "bool",
    "rendezvous": "bool", "rendezvous_time": "float64", "touchdown_time": "float64",
    "landing_offset_xy": "float64", "steps": "int64", "messages_sent": "int64",
    "messages_periodic": "int64", "message_ratio": "float64", "theta_updates": "int64",
    "messages_lost": "int64", "messages_resent": "int64", "messages_acks": "int64",
    "fallback_steps": "int64", "warm_start_resets": "int64", "feasible_all_steps": "bool",
    "violation_steps": "int64", "max_constraint_violation": "float64",
    "terminal_violated_steps": "int64", "theta_disagreement_max": "float64",
    "disagreement_steps": "int64", "theta_disagreement_final": "float64",
    "landers": "int64", "landers_landed": "int64", "touchdowns_off_platform": "int64",
    "hard_landings": "int64", "airborne": "int64", "airborne_reason": "string",
    "go_arounds": "int64", "min_height_outside_capture_m": "float64",
    "min_lander_separation_m": "float64",
    "step_ms_median": "float64", "step_ms_max": "float64",
    "elapsed_s": "float64", "steps_s": "float64", "mpc_s": "float64",
    "finished_at": "float64", "worker": "string",
}

#: Columns that depend on the machine and the moment, not on the seed.
TIMING_COLUMNS = ("step_ms_median", "step_ms_max", "elapsed_s", "steps_s", "mpc_s",
                  "finished_at", "worker")

#: A constraint is counted as violated above this amount (its units: m/s, rad, ...).
VIOLATION_TOLERANCE = 1e-3

#: Columns counted over the landers of a run (:func:`lander_columns`).
LANDER_COLUMNS = ("landers", "hard_landings", "airborne", "airborne_reason",
                  "min_height_outside_capture_m")

_SUMMARY_KEYS = [c for c in ROW_COLUMNS if c not in ("run", "seed", "reason", "violation_steps",
                                                     *LANDER_COLUMNS, *TIMING_COLUMNS)]


def lander_columns(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The :data:`LANDER_COLUMNS` of a run: counts over its landers' outcomes, the first
    airborne lander's reason, and the lowest height outside the capture radius."""
    rows = summary.get("landers") or []
    lows = [r["min_height_outside_capture_m"] for r in rows
            if r.get("min_height_outside_capture_m") is not None]
    airborne = [r for r in rows if r.get("outcome") == "airborne"]
    return {"landers": len(rows),
            "hard_landings": sum(r.get("outcome") == "hard_landing" for r in rows),
            "airborne": len(airborne),
            "airborne_reason": airborne[0]["reason"] if airborne else None,
            "min_height_outside_capture_m": min(lows) if lows else None}


@dataclass(frozen=True, kw_only=True)
class RunItem:
    """One run to do: its key, its scenario and the columns the caller adds to its row.

    Parameters
    ----------
    run
        Run index (the row's key).
    seed
        The seed the run was drawn or derived with.
    scenario
        What to run.
    columns
        Extra columns of the row (scenario parameters), computed by the caller.
    save_trajectories
        Return the run's arrays with the row.
    """

    run: int
    seed: int
    scenario: Scenario
    columns: Mapping[str, Any] = field(default_factory=dict)
    save_trajectories: bool = False


def violation_steps(arrays: Mapping[str, np.ndarray], tolerance: float = VIOLATION_TOLERANCE
                    ) -> int:
    """Steps at which an agent's state or input left its constraints by more than ``tolerance``.

    Parameters
    ----------
    arrays
        A run's arrays (``kinds``, ``t``, ``agent<i>_x`` of shape (K + 1, nx), ``agent<i>_u`` of
        shape (K, nu)).
    tolerance
        In the constraints' own units.
    """
    from ltv_mpc.models import vehicle_class
    from sim.records import RunLog

    log = RunLog.from_arrays(arrays)
    steps = log.steps
    worst = np.zeros(steps)
    for a in log.agents:
        model = vehicle_class(a.kind)()
        X, U = a.x[:steps], a.u[:steps]
        parts = [np.max(np.maximum(X - model.x_upper, model.x_lower - X), axis=1),
                 np.max(np.maximum(U - model.u_upper, model.u_lower - U), axis=1)]
        parts += [np.linalg.norm(X[:, list(c.indices)], axis=1) - c.bound
                  for c in model.norm_constraints]
        worst = np.maximum(worst, np.max(parts, axis=0))
    return int(np.sum(worst > tolerance))


def _worker() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def run_row(item: RunItem) -> tuple[dict[str, Any], dict[str, np.ndarray] | None]:
    """Run one item; return its row and (with ``save_trajectories``) its arrays.

    Never raises: an exception in the run becomes ``reason = "error: ..."``.
    """
    from sim.runner import run_scenario

    row: dict[str, Any] = dict.fromkeys(ROW_COLUMNS)
    row.update(item.columns)
    row.update(run=item.run, seed=item.seed)
    stamps: list[float] = []
    t0 = time.perf_counter()
    arrays = None
    try:
        result = run_scenario(item.scenario, on_step=lambda _info: stamps.append(
            time.perf_counter()))
    except Exception as exc:  # noqa: BLE001 -- a campaign records errors, never raises
        row.update(landed=False, complete=False, reason=f"error: {type(exc).__name__}: {exc}")
    else:
        s, arrays = result.summary, result.arrays
        row.update({k: s.get(k) for k in _SUMMARY_KEYS})
        row.update(lander_columns(s))
        row["reason"] = s["failure_reason"]
        row["violation_steps"] = violation_steps(arrays)
        row["step_ms_median"] = s["step_ms"]["median"]
        row["step_ms_max"] = s["step_ms"]["max"]
        agent_ms = np.sum([a.timing.agent for a in result.log.agents], axis=0)
        row["mpc_s"] = float(np.sum(agent_ms)) / 1000.0
        first = float(agent_ms[0]) / 1000.0 if len(agent_ms) else 0.0
        row["steps_s"] = (stamps[-1] - stamps[0] + first) if stamps else 0.0
    row["elapsed_s"] = time.perf_counter() - t0
    row["finished_at"] = time.time()
    row["worker"] = _worker()
    return row, (arrays if item.save_trajectories else None)


def error_row(item: RunItem, exc: BaseException) -> dict[str, Any]:
    """The row of a run whose worker failed (the exception is the reason)."""
    row: dict[str, Any] = dict.fromkeys(ROW_COLUMNS)
    row.update(item.columns)
    row.update(run=item.run, seed=item.seed, landed=False, complete=False,
               reason=f"error: worker: {type(exc).__name__}: {exc}")
    return row


#: ``progress(done, total)``, called after each stored row.
Progress = Callable[[int, int], None]


def execute(items: Sequence[RunItem], executor: Any, *,
            on_row: Callable[[dict[str, Any], dict[str, np.ndarray] | None], None],
            progress: Progress | None = None, done_before: int = 0,
            total: int | None = None) -> int:
    """Run every item through ``executor``; call ``on_row`` with each row as it completes.

    Parameters
    ----------
    items
        The runs to do.
    executor
        Anything with ``map_unordered(fn, items)``.
    on_row
        Receives each row and its arrays (``None`` unless the item saves trajectories).
    progress
        Called with ``(done, total)`` after each row.
    done_before, total
        Rows already done (a resumed campaign) and the campaign's size, for ``progress``.

    Returns
    -------
    int
        Rows produced.
    """
    total = total if total is not None else done_before + len(items)
    count = 0
    for i, result in executor.map_unordered(run_row, items):
        if isinstance(result, tuple):
            row, arrays = result
        else:
            row, arrays = error_row(items[i], result), None
        on_row(row, arrays)
        count += 1
        if progress is not None:
            progress(done_before + count, total)
    return count


def tqdm_progress(name: str, total: int, initial: int = 0) -> tuple[Progress, Callable[[], None]]:
    """Progress on stderr as a callback, and the function that closes it: a tqdm bar on a
    terminal; otherwise (a log file, a pipe, or without tqdm) one line per finished run,
    ``name: done/total runs``."""
    import sys

    stream = sys.stderr
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional
        tqdm = None
    if stream is None:  # no standard error at all (a detached process)
        return (lambda _done, _total: None), (lambda: None)
    if tqdm is None or not getattr(stream, "isatty", lambda: False)():
        def line(done: int, total: int) -> None:
            print(f"{name}: {done}/{total} runs", file=stream, flush=True)

        return line, (lambda: None)
    bar = tqdm(total=total, initial=initial, desc=name, unit="run", file=stream,
               mininterval=0.5, dynamic_ncols=True)

    def update(done: int, total: int) -> None:
        if total != bar.total:  # a total that grows (the envelope's bisection rounds)
            bar.total = total
        bar.update(done - bar.n)

    return update, bar.close
