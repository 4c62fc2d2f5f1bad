"""ltv-mpc: fast distributed linearized MPC of cooperating vehicles.

>>> from ltv_mpc import Quadcopter, MPC
>>> mpc = MPC(Quadcopter(), horizon=3.0, dt=0.1, Q=[30, 30, 6, 1, 1, 1, 1, 1, 1],
...           R=[1, 1, 1, 1], solver="osqp")                      # doctest: +SKIP
>>> plan = mpc.solve(x0, theta)                                     # doctest: +SKIP
"""

from ltv_mpc.controller import MPC, MPCOptions, Plan, TerminalReport, paper_cost
from ltv_mpc.errors import (
    ConfigError,
    DimensionError,
    LtvMpcError,
    SimulationError,
    SolverNotFound,
)
from ltv_mpc.models import Boat, Model, NormConstraint, Quadcopter
from ltv_mpc.solvers import SolveStatus, available_backends, known_backends

__version__ = "0.1.0"

__all__ = [
    "MPC",
    "Boat",
    "ConfigError",
    "DimensionError",
    "LtvMpcError",
    "MPCOptions",
    "Model",
    "NormConstraint",
    "Plan",
    "Quadcopter",
    "SimulationError",
    "SolveStatus",
    "SolverNotFound",
    "TerminalReport",
    "__version__",
    "available_backends",
    "known_backends",
    "paper_cost",
]
