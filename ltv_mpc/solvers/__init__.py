"""QP solver backends behind one interface, looked up by name."""

from ltv_mpc.solvers.base import Backend, BackendInfo, SolveResult, SolveStatus
from ltv_mpc.solvers.registry import (
    DEFAULT_SOLVER,
    available_backends,
    backend_info,
    known_backends,
    make_backend,
    model_settings,
    register,
)

__all__ = ["DEFAULT_SOLVER", "Backend", "BackendInfo", "SolveResult", "SolveStatus",
           "available_backends", "backend_info", "known_backends", "make_backend",
           "model_settings", "register"]
