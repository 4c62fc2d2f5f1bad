"""The small interface every QP backend implements, its status enum and the registry.

Life cycle of a backend (one per agent, for the whole run)::

    backend = make_backend("osqp", settings)
    backend.setup(problem)          # once: the pattern is fixed from here on
    backend.update(problem)         # every step: values only
    backend.warm_start(x, y)        # optional
    result = backend.solve()        # never raises on a failed solve: see result.status
"""

from __future__ import annotations

import enum
import importlib.util
import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from ltv_mpc.errors import SolverNotFound
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.qp.fused import all_finite

logger = logging.getLogger(__name__)


class SolveStatus(enum.Enum):
    """Outcome of one QP solve, the same for every backend."""

    SOLVED = "solved"
    SOLVED_INACCURATE = "solved_inaccurate"
    MAX_ITERATIONS = "max_iterations"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    NUMERICAL_ERROR = "numerical_error"
    NON_FINITE = "non_finite"
    FAILED = "failed"

    @property
    def usable(self) -> bool:
        """Whether the primal solution may be applied (solved, possibly to lower accuracy)."""
        return self in (SolveStatus.SOLVED, SolveStatus.SOLVED_INACCURATE)


@dataclass(frozen=True, kw_only=True)
class SolveResult:
    """What a backend returns.

    Parameters
    ----------
    status
        Mapped status.
    x
        Primal solution, shape (n,), or ``None`` when there is none.
    y
        Dual solution of the rows of ``A`` (OSQP sign convention), shape (m,), or ``None``.
    iterations
        Solver iterations (``-1`` when the backend does not report them).
    solve_ms
        Wall time of the solve call, in milliseconds.
    raw_status
        The backend's own status text.
    solver_ms
        The solver's own timer, in milliseconds: OSQP's ``run_time`` (the data update since the
        previous solve, refactorization included, plus the solve; for a new workspace, as in
        ``osqp_fresh``, its set-up and the solve); 0 when a rejected update kept the solver from
        running; NaN for the other backends.
        (Clarabel's ``solve_time`` came out 10-16 % above the wall time of the very call it
        times in our check, so it is not passed on.) ``solve_ms - solver_ms`` is the interface's
        overhead.
    """

    status: SolveStatus
    x: FloatArray | None
    y: FloatArray | None
    iterations: int
    solve_ms: float
    raw_status: str
    solver_ms: float = float("nan")


def checked(status: SolveStatus, x: FloatArray | None) -> SolveStatus:
    """Downgrade a usable status to ``NON_FINITE`` when the solution has NaN or inf."""
    if status.usable and (x is None or not all_finite(x)):
        return SolveStatus.NON_FINITE
    return status


class Backend(Protocol):
    """Protocol of a QP backend.

    ``settings`` are the solver's effective settings (its defaults, the vehicle's tuned
    settings, then the caller's), recorded with every run. A qpsolvers backend has no defaults
    of its own here: its ``settings`` are the keyword arguments it passes to the solver.
    """

    name: str
    conic: bool
    warm_startable: bool
    settings: dict[str, Any]

    def setup(self, problem: QPProblem) -> None: ...

    def update(self, problem: QPProblem) -> None: ...

    def warm_start(self, x: FloatArray, y: FloatArray | None) -> None: ...

    def solve(self) -> SolveResult: ...


@dataclass(frozen=True)
class BackendInfo:
    """Registry entry: how to build a backend and which extra installs it.

    ``vehicle_settings`` maps a model's ``kind`` to settings tuned for that vehicle's QP; they
    override the backend's defaults key by key for that vehicle, and the caller's settings
    override both. The backend built by ``factory`` must expose its effective settings as
    ``settings`` (see :class:`Backend`).
    """

    name: str
    factory: Callable[[str, Mapping[str, Any]], Backend]
    module: str
    extra: str
    conic: bool
    vehicle_settings: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)


_REGISTRY: dict[str, BackendInfo] = {}

#: qpsolvers backends we support and test, with the PyPI module that provides each.
QPSOLVERS_BACKENDS: dict[str, str] = {
    "piqp": "piqp",
    "daqp": "daqp",
    "proxqp": "proxsuite",
    "highs": "highspy",
    "quadprog": "quadprog",
    "scs": "scs",
    "ecos": "ecos",
    "cvxopt": "cvxopt",
    "qpalm": "qpalm",
    "gurobi": "gurobipy",
    "mosek": "mosek",
    "cplex": "cplex",
    "hpipm": "hpipm_python",
    "qpoases": "qpoases",
    "kvxopt": "kvxopt",
    "clarabel_qp": "clarabel",
    "osqp_qpsolvers": "osqp",
}


def register(info: BackendInfo) -> None:
    """Add a backend to the registry (used by the backend modules)."""
    _REGISTRY[info.name] = info


def _ensure_registered() -> None:
    if _REGISTRY:
        return
    from ltv_mpc.solvers import clarabel_, osqp_, qpsolvers_

    osqp_.register_backend()
    clarabel_.register_backend()
    qpsolvers_.register_backends()


def known_backends() -> tuple[str, ...]:
    """Every backend name ltv-mpc knows, installed or not."""
    _ensure_registered()
    return tuple(_REGISTRY)


def available_backends() -> tuple[str, ...]:
    """Backend names whose package is importable on this machine."""
    _ensure_registered()
    return tuple(name for name, info in _REGISTRY.items()
                 if importlib.util.find_spec(info.module) is not None)


def backend_info(name: str) -> BackendInfo:
    """Look a backend up, raising :class:`SolverNotFound` when unknown or not installed."""
    _ensure_registered()
    info = _REGISTRY.get(name)
    if info is None:
        raise SolverNotFound(
            f"solver: got {name!r}, expected one of {', '.join(sorted(_REGISTRY))}")
    if importlib.util.find_spec(info.module) is None:
        raise SolverNotFound(
            f"solver {name!r} needs the Python package {info.module!r}: "
            f"pip install 'ltv-mpc[{info.extra}]'")
    return info


def vehicle_settings(name: str, kind: str | None) -> dict[str, Any]:
    """The settings of backend ``name`` tuned for a vehicle.

    Parameters
    ----------
    name
        Backend name, as for ``MPC(solver=...)``.
    kind
        The model's ``kind`` (``"quadcopter"``, ``"boat"``, ...); ``None`` for none.

    Returns
    -------
    dict
        A new dict of the settings that override the backend's defaults for that vehicle;
        empty when the backend has none for it (a custom model's kind, for instance).

    Raises
    ------
    SolverNotFound
        If ``name`` is unknown or its package is not installed.
    """
    info = backend_info(name)
    if kind is None:
        return {}
    return dict(info.vehicle_settings.get(kind, {}))


def make_backend(name: str, settings: Mapping[str, Any] | None = None, *,
                 kind: str | None = None) -> Backend:
    """Build the backend ``name``.

    Parameters
    ----------
    name
        Backend name, as for ``MPC(solver=...)``.
    settings
        Solver settings; they override, key by key, the vehicle's tuned settings, which
        override the backend's defaults.
    kind
        The model's ``kind``, which selects the vehicle's tuned settings (none if ``None``).

    Returns
    -------
    Backend
        Not set up yet; its ``settings`` are the effective ones.

    Raises
    ------
    SolverNotFound
        If ``name`` is unknown or its package is not installed.
    """
    info = backend_info(name)
    tuned = dict(info.vehicle_settings.get(kind, {})) if kind is not None else {}
    if tuned:
        logger.debug("%s for %s: tuned settings %s, caller's %s", name, kind, tuned,
                     dict(settings or {}))
    return info.factory(name, {**tuned, **(settings or {})})
