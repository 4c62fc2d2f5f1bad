"""The tail of the step times: how many steps exceed a threshold, and where they are.

A real-time loop budgets for its worst step, so each benchmark record carries, besides the
median, ``p99`` and ``max``, the steps slower than :data:`TAIL_MS` and what was happening at
them. The flags come from the run's step records:

``negotiating``
    The step belongs to the theta negotiation (``StepInfo.negotiating``).
``theta_moved``
    The theta of this step's OCP differs from the previous step's, or the agent moved theta at
    this step (``AgentReport.theta``, ``AgentReport.updated``).
``cuts_resolved``
    The MPC re-solved its QP for cutting planes (``Plan.terminal.resolves > 0``).

A step can carry several flags; ``none_of_these`` counts the slow steps with none.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

#: Threshold of the tail, in milliseconds.
TAIL_MS = 1.0
TAIL_FLAGS = ("negotiating", "theta_moved", "cuts_resolved")


def tail_summary(step_ms: ArrayLike, flags: Mapping[str, ArrayLike] | None = None, *,
                 steps: ArrayLike | None = None, threshold_ms: float = TAIL_MS,
                 ) -> dict[str, Any]:
    """Count the steps slower than ``threshold_ms`` and classify them by ``flags``.

    Parameters
    ----------
    step_ms
        Step times, in milliseconds, shape (K,) (repeats may be pooled).
    flags
        Boolean arrays of shape (K,), by name (see :data:`TAIL_FLAGS`); none for a controller
        without them (a baseline).
    steps
        Sampling index ``k`` of each entry, shape (K,); default ``0 .. K - 1``.
    threshold_ms
        The threshold, in milliseconds (strictly slower steps count).

    Returns
    -------
    dict
        ``threshold_ms``, ``steps_above`` (count), ``of_steps`` (K), ``where`` (slow steps per
        flag, plus ``none_of_these``) and ``k`` (the sorted distinct indices of slow steps).
    """
    v = np.asarray(step_ms, dtype=float).ravel()
    k = np.arange(v.size) if steps is None else np.asarray(steps, dtype=int).ravel()
    if k.shape != v.shape:
        raise ValueError(f"steps: got shape {k.shape}, expected {v.shape}")
    slow = v > threshold_ms
    flagged = np.zeros(v.size, dtype=bool)
    where: dict[str, int] = {}
    for name, values in (flags or {}).items():
        f = np.asarray(values, dtype=bool).ravel()
        if f.shape != v.shape:
            raise ValueError(f"flags[{name!r}]: got shape {f.shape}, expected {v.shape}")
        where[name] = int(np.sum(slow & f))
        flagged |= f
    where["none_of_these"] = int(np.sum(slow & ~flagged))
    return {"threshold_ms": float(threshold_ms), "steps_above": int(np.sum(slow)),
            "of_steps": int(v.size), "where": where,
            "k": sorted({int(i) for i in k[slow]})}


def pooled_tail(step_ms: Sequence[ArrayLike], flags: Sequence[Mapping[str, ArrayLike]] | None,
                *, skip_first: bool = True, threshold_ms: float = TAIL_MS) -> dict[str, Any]:
    """:func:`tail_summary` of several repeats of a loop, each one's first step left out.

    Parameters
    ----------
    step_ms
        Per repeat, the step times in milliseconds, shape (K_r,).
    flags
        Per repeat, the flags of :func:`tail_summary` (shape (K_r,) each), or None.
    skip_first
        Leave out each repeat's first step (the cold start, as the step statistics do).
    """
    start = 1 if skip_first else 0
    times = [np.asarray(t, dtype=float).ravel() for t in step_ms]
    k = np.concatenate([np.arange(start, t.size) for t in times]) if times else np.zeros(0)
    v = np.concatenate([t[start:] for t in times]) if times else np.zeros(0)
    pooled: dict[str, np.ndarray] | None = None
    if flags:
        names = list(flags[0])
        pooled = {n: np.concatenate([np.asarray(f[n], dtype=bool).ravel()[start:]
                                     for f in flags]) for n in names}
    return tail_summary(v, pooled, steps=k, threshold_ms=threshold_ms)
