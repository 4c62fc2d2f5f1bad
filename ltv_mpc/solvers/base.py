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
from dataclasses import dataclass
from typing import Any, Protocol

from ltv_mpc.errors import SolverNotFound, abbreviated
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.qp.fused import all_finite
from ltv_mpc.validation import settings_mapping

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
    """Registry entry: how to build a backend and how to install it.

    The backend built by ``factory`` must expose its effective settings as ``settings`` (see
    :class:`Backend`). Per-vehicle tuning is not kept here: it is the model's
    ``solver_settings`` (see :func:`make_backend`).

    Attributes
    ----------
    name
        The name of ``MPC(solver=...)``.
    factory
        ``factory(name, settings) -> Backend``.
    module
        The Python module the backend imports (checked with ``importlib.util.find_spec``).
    extra
        The extra of ``ltv-mpc`` that installs it (a key of ``[project.optional-dependencies]``
        in ``pyproject.toml``), or ``None`` when there is none.
    conic
        Whether the backend takes exact second-order cones.
    package
        The PyPI package that provides ``module`` (the hint when there is no extra).
    """

    name: str
    factory: Callable[[str, Mapping[str, Any]], Backend]
    module: str
    extra: str | None
    conic: bool
    package: str = ""

    @property
    def install_hint(self) -> str:
        """The command that installs this backend's package."""
        if self.extra is not None:
            return f"pip install 'ltv-mpc[{self.extra}]'"
        return f"pip install {self.package or self.module}"


_REGISTRY: dict[str, BackendInfo] = {}

#: qpsolvers backends we support and test: the module each imports, and the extra of
#: ``ltv-mpc`` that installs it (``None``: no extra, the hint is ``pip install <package>``).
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

#: The extras of ``pyproject.toml`` that install a qpsolvers backend (a test checks them).
QPSOLVERS_EXTRAS: dict[str, str] = {
    "piqp": "piqp", "daqp": "daqp", "proxqp": "proxqp", "highs": "highs",
    "quadprog": "quadprog", "scs": "scs", "ecos": "ecos", "clarabel_qp": "clarabel",
    "osqp_qpsolvers": "osqp",
}

#: Extra for the names that are not in the registry: the bundle of the supported solvers.
ALL_SOLVERS_EXTRA = "solvers"


def register(info: BackendInfo) -> None:
    """Add a backend to the registry (the built-ins are registered first, whatever the order)."""
    _ensure_registered()
    _REGISTRY[info.name] = info


_BUILTINS_REGISTERED = False


def _ensure_registered() -> None:
    """Register the built-in backends once (a user's :func:`register` call does not skip it)."""
    global _BUILTINS_REGISTERED
    if _BUILTINS_REGISTERED:
        return
    _BUILTINS_REGISTERED = True
    from ltv_mpc.solvers import clarabel_, osqp_, qpsolvers_

    builtin: dict[str, BackendInfo] = {}
    for module in (osqp_, clarabel_):
        for info in module.backend_infos():
            builtin[info.name] = info
    for info in qpsolvers_.backend_infos():
        builtin[info.name] = info
    # the user's entries registered before this call keep precedence over built-ins of that name
    for name, info in builtin.items():
        _REGISTRY.setdefault(name, info)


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
    """Look a backend up, raising :class:`SolverNotFound` when unknown or not installed.

    Both messages end with a true install hint: the backend's extra of ``ltv-mpc`` (or its
    PyPI package when it has no extra), or for an unknown name the bundle of supported solvers.
    """
    _ensure_registered()
    info = _REGISTRY.get(name) if isinstance(name, str) else None
    if info is None:
        raise SolverNotFound(
            f"solver: got {abbreviated(name)}, expected one of {', '.join(sorted(_REGISTRY))} "
            f"(more solvers: pip install 'ltv-mpc[{ALL_SOLVERS_EXTRA}]')")
    if importlib.util.find_spec(info.module) is None:
        raise SolverNotFound(
            f"solver {name!r} needs the Python package {info.module!r}: {info.install_hint}")
    return info


def model_settings(name: str, model: Any) -> dict[str, Any]:
    """The settings of backend ``name`` tuned for a vehicle: ``model.solver_settings[name]``.

    Parameters
    ----------
    name
        Backend name, as for ``MPC(solver=...)``.
    model
        A model instance or class (anything with a ``solver_settings`` mapping), or ``None``.

    Returns
    -------
    dict
        A new dict of the settings that override the backend's defaults for that vehicle;
        empty when the model has none for this backend.

    Raises
    ------
    SolverNotFound
        If ``name`` is unknown or its package is not installed.
    """
    backend_info(name)
    tuned = getattr(model, "solver_settings", None) or {}
    return dict(tuned.get(name, {}))


def make_backend(name: str, settings: Mapping[str, Any] | None = None, *,
                 model: Any = None) -> Backend:
    """Build the backend ``name``: its defaults, then the model's settings, then the caller's.

    Parameters
    ----------
    name
        Backend name, as for ``MPC(solver=...)``.
    settings
        Solver settings; they override, key by key, the model's tuned settings for this backend
        (``model.solver_settings[name]``), which override the backend's defaults.
    model
        The vehicle model (instance or class) whose ``solver_settings`` apply; ``None``: none.

    Returns
    -------
    Backend
        Not set up yet; its ``settings`` are the effective ones.

    Raises
    ------
    SolverNotFound
        If ``name`` is unknown or its package is not installed.
    ConfigError
        If ``settings`` is not a mapping of setting names.
    """
    info = backend_info(name)
    caller = settings_mapping("solver_settings", settings)
    tuned = model_settings(name, model)
    if tuned:
        logger.debug("%s for %s: tuned settings %s, caller's %s", name,
                     getattr(model, "kind", model), tuned, caller)
    return info.factory(name, {**tuned, **caller})
