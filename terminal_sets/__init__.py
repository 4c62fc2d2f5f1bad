"""Terminal ingredients (K, P, kappa, alpha_bar), ellipsoids, inner polytopes and their checks."""

from terminal_sets.ellipsoid import InnerPolytope, inner_polytope, p_norm, tangent_cut, whitening
from terminal_sets.ingredients import (
    TerminalIngredients,
    discrete_riccati_weight,
    kappa_bound,
    lqr_gain,
    lyapunov_weight,
    steady_state_linearization,
)

__all__ = [
    "InnerPolytope",
    "TerminalIngredients",
    "discrete_riccati_weight",
    "inner_polytope",
    "kappa_bound",
    "lqr_gain",
    "lyapunov_weight",
    "p_norm",
    "steady_state_linearization",
    "tangent_cut",
    "whitening",
]
