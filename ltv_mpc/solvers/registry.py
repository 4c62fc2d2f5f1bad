"""The backend registry: every built-in backend is registered when this module is imported.

A backend is looked up by name (:func:`backend_info`), then built (:func:`make_backend`): its
defaults, then the model's tuned settings for it (``Model.solver_settings``), then the
caller's. A missing or unknown solver is a :class:`~ltv_mpc.errors.SolverNotFound` whose hint
names an extra of ``ltv-mpc`` that exists (or the plain ``pip install <package>``).
"""

from __future__ import annotations

import importlib.util
import logging
from collections.abc import Mapping
from typing import Any

from ltv_mpc.errors import SolverNotFound, abbreviated
from ltv_mpc.solvers import clarabel_, ipm_, osqp_, qpsolvers_
from ltv_mpc.solvers.base import Backend, BackendInfo
from ltv_mpc.validation import settings_mapping

logger = logging.getLogger(__name__)

#: Extra for the names that are not in the registry: the bundle of the supported solvers.
ALL_SOLVERS_EXTRA = "solvers"

#: The backend of ``MPC(solver=...)`` and of a scenario without ``solver``: OSQP, native and
#: warm-started, within an iteration budget, then the interior point, warm
#: (:mod:`ltv_mpc.solvers.ipm_`): OSQP's median step with a bounded worst one (docs/tuning.md,
#: "Cutting the tail"). ``"osqp"`` alone is the paper's reproduction.
DEFAULT_SOLVER = "osqp_ipm"

#: Every registered backend by name; the built-ins first, filled at import.
_REGISTRY: dict[str, BackendInfo] = {
    info.name: info
    for info in (*osqp_.backend_infos(), *ipm_.backend_infos(), *clarabel_.backend_infos(),
                 *qpsolvers_.backend_infos())
}


def register(info: BackendInfo) -> None:
    """Add a backend to the registry (or replace the one of that name)."""
    if not isinstance(info, BackendInfo):
        raise TypeError(f"register: got {type(info).__name__}, expected a BackendInfo")
    _REGISTRY[info.name] = info


def known_backends() -> tuple[str, ...]:
    """Every backend name ltv-mpc knows, installed or not."""
    return tuple(_REGISTRY)


def available_backends() -> tuple[str, ...]:
    """Backend names whose package is importable on this machine."""
    return tuple(name for name, info in _REGISTRY.items()
                 if importlib.util.find_spec(info.module) is not None)


def backend_info(name: str) -> BackendInfo:
    """Look a backend up, raising :class:`SolverNotFound` when unknown or not installed.

    Both messages end with a true install hint: the backend's extra of ``ltv-mpc`` (or its
    PyPI package when it has no extra), or for an unknown name the bundle of supported solvers.
    """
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
