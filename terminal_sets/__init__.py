"""Terminal ingredients (K, P, kappa, alpha_bar), ellipsoids, inner polytopes and their checks."""

from terminal_sets.alpha import ConstraintRadius, constraint_radii, max_decrease
from terminal_sets.compute import compute_terminal_ingredients
from terminal_sets.ellipsoid import (
    InnerPolytope,
    inner_polytope,
    inner_polytope_vertices,
    inscribed_box_volume_ratio,
    lemma2_alpha,
    p_norm,
    tangent_cut,
    whitening,
)
from terminal_sets.ingredients import (
    Stabilizability,
    TerminalIngredients,
    discrete_riccati_weight,
    kappa_bound,
    lqr_gain,
    lyapunov_weight,
    pbh_stabilizable,
    stabilizability,
    steady_state_linearization,
    zero_order_hold,
)
from terminal_sets.verify import (
    PolytopeReport,
    SimulationReport,
    check_inner_polytope,
    simulate_terminal_set,
)

__all__ = [
    "ConstraintRadius",
    "InnerPolytope",
    "PolytopeReport",
    "SimulationReport",
    "Stabilizability",
    "TerminalIngredients",
    "check_inner_polytope",
    "compute_terminal_ingredients",
    "constraint_radii",
    "discrete_riccati_weight",
    "inner_polytope",
    "inner_polytope_vertices",
    "inscribed_box_volume_ratio",
    "kappa_bound",
    "lemma2_alpha",
    "lqr_gain",
    "lyapunov_weight",
    "max_decrease",
    "p_norm",
    "pbh_stabilizable",
    "simulate_terminal_set",
    "stabilizability",
    "steady_state_linearization",
    "tangent_cut",
    "whitening",
    "zero_order_hold",
]
