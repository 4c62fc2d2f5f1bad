"""ltv-mpc: fast distributed linearized MPC of cooperating vehicles.

>>> from ltv_mpc import Quadcopter, MPC
>>> mpc = MPC(Quadcopter(), horizon=3.0, dt=0.1, Q=[30, 30, 6, 1, 1, 1, 1, 1, 1],
...           R=[1, 1, 1, 1], solver="osqp")                      # doctest: +SKIP
>>> plan = mpc.solve(x0, theta)                                     # doctest: +SKIP

The controller's names (``MPC``, ``MPCOptions``, ``Plan``, ``TerminalReport``, ``paper_cost``)
are loaded on first access (PEP 562), so that ``import ltv_mpc.models`` from a lower layer
(``terminal_sets``) does not import the controller (layer 3). ``from ltv_mpc import MPC`` works
as usual; they are documented in :mod:`ltv_mpc.controller` and left out of ``__all__`` (a
star-import does not load the controller).
"""

from typing import TYPE_CHECKING, Any

from ltv_mpc.errors import (
    ConfigError,
    DimensionError,
    LtvMpcError,
    SimulationError,
    SolverNotFound,
)
from ltv_mpc.models import Boat, Model, NormConstraint, Quadcopter
from ltv_mpc.solvers import SolveStatus, available_backends, known_backends

if TYPE_CHECKING:
    from ltv_mpc.controller import MPC as MPC
    from ltv_mpc.controller import MPCOptions as MPCOptions
    from ltv_mpc.controller import Plan as Plan
    from ltv_mpc.controller import TerminalReport as TerminalReport
    from ltv_mpc.controller import paper_cost as paper_cost

__version__ = "0.1.0"

_CONTROLLER_NAMES = ("MPC", "MPCOptions", "Plan", "TerminalReport", "paper_cost")


def __getattr__(name: str) -> Any:
    """The controller's names, imported on first access (PEP 562)."""
    if name in _CONTROLLER_NAMES:
        import ltv_mpc.controller as controller

        value = getattr(controller, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ltv_mpc' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The module's names, the lazily loaded ones included."""
    return sorted(set(globals()) | set(_CONTROLLER_NAMES))


__all__ = [
    "Boat",
    "ConfigError",
    "DimensionError",
    "LtvMpcError",
    "Model",
    "NormConstraint",
    "Quadcopter",
    "SimulationError",
    "SolveStatus",
    "SolverNotFound",
    "__version__",
    "available_backends",
    "known_backends",
]
