"""Fault injection for tests and campaigns: a QP backend that fails on a seeded schedule.

:class:`FailingBackend` wraps any backend of :mod:`ltv_mpc.solvers` and makes chosen solve calls
fail as a real solver would: with a failure status, an iteration limit, infeasibility, or a
solution full of NaN (which the :func:`ltv_mpc.solvers.base.checked` contract turns into
``NON_FINITE``). The controller then applies its fallback (the shifted previous plan with the
terminal feedback appended, clipped to U). :func:`inject_faults` installs the wrapper on an
:class:`ltv_mpc.MPC` from outside the controller::

    mpc = MPC(...)
    inject_faults(mpc, FaultConfig(every=5, seed=0))   # 1 solve in 5 fails

The schedule is exact and seeded: the solve calls are cut into consecutive blocks of ``every``
calls and exactly one call per block, at a seeded position, fails.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ltv_mpc.errors import bad_value
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.solvers.base import Backend, SolveResult, SolveStatus, checked

#: Fault modes and the status a failing solve reports.
FAULT_MODES: dict[str, SolveStatus] = {
    "failed": SolveStatus.FAILED,
    "max_iterations": SolveStatus.MAX_ITERATIONS,
    "infeasible": SolveStatus.PRIMAL_INFEASIBLE,
    "non_finite": SolveStatus.NON_FINITE,
}


@dataclass(frozen=True, kw_only=True)
class FaultConfig:
    """Which solve calls fail, and how.

    Parameters
    ----------
    every
        One solve call in ``every`` fails (integer >= 1; 1 makes every call fail).
    seed
        Seed of the position of the failing call within each block.
    mode
        ``"failed"``, ``"max_iterations"``, ``"infeasible"`` or ``"non_finite"`` (a
        solution with NaN entries returned as solved, which the check downgrades).
    """

    every: int
    seed: int = 0
    mode: str = "failed"

    def __post_init__(self) -> None:
        if isinstance(self.every, bool) or not isinstance(self.every, int) or self.every < 1:
            raise bad_value("faults.every", self.every, "an integer >= 1")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise bad_value("faults.seed", self.seed, "an integer >= 0")
        if self.mode not in FAULT_MODES:
            raise bad_value("faults.mode", self.mode, f"one of {', '.join(FAULT_MODES)}")


class FaultSchedule:
    """Seeded schedule: exactly one failing call in each block of ``every`` calls."""

    def __init__(self, every: int, seed: int = 0) -> None:
        self.every = int(every)
        self._rng = np.random.default_rng(seed)
        self._calls = 0
        self._fail_at = 0

    def next_fails(self) -> bool:
        """Advance by one call; whether this call fails."""
        position = self._calls % self.every
        if position == 0:
            self._fail_at = int(self._rng.integers(self.every))
        self._calls += 1
        return position == self._fail_at


class FailingBackend:
    """A backend wrapper whose solves fail on a :class:`FaultSchedule`.

    Parameters
    ----------
    inner
        The real backend; every call is forwarded to it (a failing call solves too, so the
        inner workspace stays in the state a real failure would leave it in).
    config
        Schedule and mode of the faults.

    Attributes
    ----------
    calls, failures
        Solve calls so far, and how many were made to fail.
    """

    def __init__(self, inner: Backend, config: FaultConfig) -> None:
        self.inner = inner
        self.config = config
        self.name = f"{inner.name}+faults"
        self.conic = inner.conic
        self.warm_startable = inner.warm_startable
        self.settings = inner.settings
        self.schedule = FaultSchedule(config.every, config.seed)
        self.calls = 0
        self.failures = 0

    def setup(self, problem: QPProblem) -> None:
        """Forward to the inner backend."""
        self.inner.setup(problem)

    def update(self, problem: QPProblem) -> None:
        """Forward to the inner backend."""
        self.inner.update(problem)

    def warm_start(self, x: FloatArray, y: FloatArray | None) -> None:
        """Forward to the inner backend."""
        self.inner.warm_start(x, y)

    def solve(self) -> SolveResult:
        """Solve with the inner backend, then fail the result if the schedule says so."""
        result = self.inner.solve()
        self.calls += 1
        if not self.schedule.next_fails():
            return result
        self.failures += 1
        status = FAULT_MODES[self.config.mode]
        x: FloatArray | None = None
        if self.config.mode == "non_finite" and result.x is not None:
            x = np.full_like(result.x, np.nan)
            status = checked(SolveStatus.SOLVED, x)
        return SolveResult(status=status, x=x, y=None, iterations=result.iterations,
                           solve_ms=result.solve_ms, raw_status=f"injected {self.config.mode}")


def inject_faults(mpc: Any, config: FaultConfig) -> FailingBackend:
    """Wrap ``mpc.backend`` in a :class:`FailingBackend`; returns the wrapper.

    Only the real-time backend is wrapped: a conic cold-start delegate (used by QP backends
    with the ellipsoidal terminal set at ``t0``) keeps its own backend.
    """
    wrapper = FailingBackend(mpc.backend, config)
    mpc.backend = wrapper
    return wrapper
