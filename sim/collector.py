"""Python's cyclic garbage collector kept out of the control steps.

A collection of the older generations traverses every object the collector tracks, so in a
long process (a campaign's worker after many runs, a benchmark) it is long, and it falls inside
whichever step allocates when a threshold is crossed: the step's time then says more about the
process's history than about the controller. :class:`StepCollector` freezes what
the set-up built (:func:`gc.freeze`: never traversed again while frozen), disables the automatic
collector for the loop, and collects where the loop says, between two steps, after the step's
inputs are out: the youngest generation after every step, the middle one every
``middle_every`` steps. The oldest is collected only after the loop (the automatic collector is
back then), so the cycles that reach it during a run wait until its end. What the collections
between steps take is counted (:meth:`StepCollector.summary`).

The collector's state is the process's: a loop inside another's (a run inside a benchmark that
already holds one) leaves the outer loop's settings alone, and a caller's own
:func:`gc.freeze` stays as it was. The promise "never inside a step" holds for one loop at a
time per process: two loops in two threads collect inside each other's steps.
"""

from __future__ import annotations

import gc
import threading
import time
from types import TracebackType
from typing import Any

from ltv_mpc.errors import bad_value

_LOCK = threading.Lock()
_DEPTH = 0  # loops holding the collector now (the outermost froze and disabled it)
_WAS_ENABLED = True  # the automatic collector's state before the outermost loop
_FROZE = False  # whether the outermost loop froze (not when the caller had frozen already)


class StepCollector:
    """The garbage collector between the steps of one loop (a context manager).

    Parameters
    ----------
    middle_every
        Collect the middle generation (1) every this many steps, the youngest (0) at the others.
    """

    def __init__(self, middle_every: int = 10) -> None:
        if isinstance(middle_every, bool) or not isinstance(middle_every, int) \
                or middle_every < 1:
            raise bad_value("middle_every", middle_every, "an integer >= 1")
        self.middle_every = middle_every
        self.steps = 0
        #: milliseconds of the collections between steps: the longest, and in all
        self.max_ms = 0.0
        self.total_ms = 0.0

    def __enter__(self) -> StepCollector:
        global _DEPTH, _WAS_ENABLED, _FROZE
        with _LOCK:
            if _DEPTH == 0:
                _WAS_ENABLED = gc.isenabled()
                gc.disable()
                _FROZE = gc.get_freeze_count() == 0
                if _FROZE:
                    gc.collect(1)  # the young garbage goes now, not frozen for the loop
                    gc.freeze()
            _DEPTH += 1
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        global _DEPTH
        with _LOCK:
            if _DEPTH == 0:
                raise RuntimeError("StepCollector: __exit__ without __enter__")
            _DEPTH -= 1
            if _DEPTH == 0:
                if _FROZE:
                    gc.unfreeze()
                if _WAS_ENABLED:
                    gc.enable()

    def between_steps(self) -> None:
        """Collect the young generations now (the step's inputs are out)."""
        start = time.perf_counter()
        self.steps += 1
        gc.collect(1 if self.steps % self.middle_every == 0 else 0)
        ms = 1e3 * (time.perf_counter() - start)
        self.max_ms = max(self.max_ms, ms)
        self.total_ms += ms

    def summary(self) -> dict[str, Any]:
        """``steps``, ``max_ms`` and ``total_ms`` of the collections between steps."""
        return {"steps": self.steps, "max_ms": self.max_ms, "total_ms": self.total_ms}
