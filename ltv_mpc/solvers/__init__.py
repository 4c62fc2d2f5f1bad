"""QP solver backends behind one interface, looked up by name."""

from ltv_mpc.solvers.base import (
    Backend,
    SolveResult,
    SolveStatus,
    available_backends,
    backend_info,
    known_backends,
    make_backend,
    vehicle_settings,
)

__all__ = ["Backend", "SolveResult", "SolveStatus", "available_backends", "backend_info",
           "known_backends", "make_backend", "vehicle_settings"]
