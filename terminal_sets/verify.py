"""Checks of the terminal ingredients: closed-loop simulation and the inner polytope.

:func:`simulate_terminal_set` integrates the nonlinear model under the local feedback
``u = u_bar + K (x - x_bar)`` (applied continuously: every RK4 stage uses the feedback, so the
integrator solves the autonomous closed loop) from seeded points on and inside the boundary of
``||x - x_bar||_P <= alpha`` and checks at every step ``t_k = k dt``:

* invariance, ``V_f(t_k) <= alpha^2`` with ``V_f = ||x - x_bar||_P^2``;
* decrease, ``V_f(t_{k+1}) <= V_f(t_k) exp(-c mu dt)`` with ``mu = lambda_min(P^-1 Q*)`` and
  ``c = 1`` (variant ``"full"``: ``dV_f/dt <= -||d||_{Q*}^2 <= -mu V_f``) or ``c = 1/2``
  (``"half"``); by Gronwall the decrease condition on the ball implies it on every step;
* the state box, norm and input constraints.

``Q* = Q + K^T R K`` is recovered from the Lyapunov equation, ``Q* = -((A_K + kappa I)^T P +
P (A_K + kappa I))``, so the check needs only the ingredients.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ltv_mpc.discretize import rk4_batch
from ltv_mpc.errors import bad_value
from ltv_mpc.models.base import FloatArray, Model
from terminal_sets.alpha import VARIANTS, unit_ball_samples
from terminal_sets.ellipsoid import (
    InnerPolytope,
    inner_polytope_vertices,
    p_norm,
    whitening,
)
from terminal_sets.ingredients import TerminalIngredients, steady_state_linearization

BoolArray = NDArray[np.bool_]
CONSTRAINT_TOL = 1e-9
DECREASE_RTOL = 1e-7


@dataclass(frozen=True, kw_only=True)
class SimulationReport:
    """Outcome of :func:`simulate_terminal_set`.

    Attributes
    ----------
    n_points
        Number of initial states simulated.
    n_steps
        Number of RK4 steps per trajectory.
    dt
        Step length, s.
    alpha
        Radius of the set checked (P-norm).
    violations
        Per check, the number of trajectories that violate it at some step (tolerances
        ``CONSTRAINT_TOL`` absolute, ``DECREASE_RTOL`` relative).
    worst_margins
        Per check, the smallest margin over all points and steps: ``1 - V_f / alpha^2``
        (``"invariance"``), ``(V_f(t_k) e^{-c mu dt} - V_f(t_{k+1})) / alpha^2``
        (``"decrease"``), and ``bound - value`` in the constraint's unit for each constraint.
    """

    n_points: int
    n_steps: int
    dt: float
    alpha: float
    violations: dict[str, int]
    worst_margins: dict[str, float]

    @property
    def n_violations(self) -> int:
        """Total number of (check, trajectory) violations."""
        return sum(self.violations.values())


def decrease_rate(model: Model, ingredients: TerminalIngredients) -> float:
    """``mu = lambda_min(P^-1 Q*)``, 1/s, with ``Q*`` recovered from the Lyapunov equation."""
    A, B = steady_state_linearization(model)
    P = ingredients.P
    A_shift = A + B @ ingredients.K + ingredients.kappa * np.eye(model.nx)
    Q_star = -(A_shift.T @ P + P @ A_shift)
    W_inv = np.linalg.inv(whitening(P))
    return float(np.min(np.linalg.eigvalsh(W_inv.T @ Q_star @ W_inv)))


def boundary_and_inner_points(P: FloatArray, alpha: float, n_points: int,
                              seed: int) -> FloatArray:
    """Seeded deviations ``d``, shape (n_points, nx): half on ``||d||_P = alpha``, half inside."""
    Z = unit_ball_samples(P.shape[0], n_points, seed + 1)
    return np.asarray(alpha * np.linalg.solve(whitening(P), Z.T).T, dtype=np.float64)


def _constraint_slacks(model: Model, X: FloatArray, U: FloatArray) -> dict[str, FloatArray]:
    slacks: dict[str, FloatArray] = {}
    for i, name in enumerate(model.state_names):
        lo, up = model.x_lower[i], model.x_upper[i]
        if np.isfinite(lo) or np.isfinite(up):
            slacks[f"|{name}|"] = np.minimum(up - X[:, i], X[:, i] - lo)
    for j, name in enumerate(model.input_names):
        slacks[name] = np.minimum(model.u_upper[j] - U[:, j], U[:, j] - model.u_lower[j])
    for cons in model.norm_constraints:
        slacks[cons.name] = cons.bound - np.linalg.norm(X[:, list(cons.indices)], axis=1)
    return slacks


def simulate_terminal_set(model: Model, ingredients: TerminalIngredients, *,
                          alpha: float | None = None, n_points: int = 2000,
                          duration: float = 3.0, dt: float = 0.01, variant: str = "full",
                          seed: int = 0) -> SimulationReport:
    """Simulate the nonlinear closed loop from the terminal set and check it (module doc).

    Parameters
    ----------
    model
        The vehicle model (steady state of ``theta = 0``).
    ingredients
        ``K``, ``P``, ``kappa`` and, unless ``alpha`` is given, the radius ``alpha_bar``.
    alpha
        Radius to check instead of ``ingredients.alpha_bar`` (P-norm), positive.
    n_points
        Number of initial states, >= 2.
    duration
        Simulated time, s.
    dt
        RK4 step, s.
    variant
        Decrease condition the ingredients were computed with: ``"full"`` or ``"half"``.
    seed
        Seed of the initial states.

    Returns
    -------
    SimulationReport
        Violation counts and worst margins.
    """
    radius = ingredients.alpha_bar if alpha is None else float(alpha)
    if not (np.isfinite(radius) and radius > 0):
        raise bad_value("alpha", alpha, "a positive finite radius")
    if variant not in VARIANTS:
        raise bad_value("variant", variant, f"one of {', '.join(map(repr, VARIANTS))}")
    if n_points < 2:
        raise bad_value("n_points", n_points, "an integer >= 2")
    x_bar, u_bar = model.steady_state(np.zeros(3))
    K, P = ingredients.K, ingredients.P
    decay = np.exp(-(1.0 if variant == "full" else 0.5) * decrease_rate(model, ingredients) * dt)
    n_steps = max(1, round(duration / dt))

    def closed_loop(X: FloatArray) -> FloatArray:
        return model.f(X, u_bar + (X - x_bar) @ K.T)

    X = x_bar + boundary_and_inner_points(P, radius, n_points, seed)
    V = p_norm(X - x_bar, P) ** 2
    tracker = _MarginTracker(n_points)
    for step in range(n_steps + 1):
        U = u_bar + (X - x_bar) @ K.T
        for name, slack in _constraint_slacks(model, X, U).items():
            tracker.add(name, slack, slack < -CONSTRAINT_TOL)
        if step == n_steps:
            break
        X = rk4_batch(closed_loop, X, dt)
        V_next = p_norm(X - x_bar, P) ** 2
        invariance = 1.0 - V_next / radius**2
        tracker.add("invariance", invariance, invariance < -DECREASE_RTOL)
        decrease = (V * decay - V_next) / radius**2
        tracker.add("decrease", decrease, V_next > V * decay * (1.0 + DECREASE_RTOL) + 1e-15)
        V = V_next
    return SimulationReport(n_points=n_points, n_steps=n_steps, dt=dt, alpha=radius,
                            violations=tracker.counts(), worst_margins=tracker.worst)


class _MarginTracker:
    """Running worst margin and set of violating trajectories per check."""

    def __init__(self, n_points: int) -> None:
        self.worst: dict[str, float] = {}
        self.flags: dict[str, BoolArray] = {}
        self.n_points = n_points

    def add(self, name: str, margin: FloatArray, violated: BoolArray) -> None:
        self.worst[name] = min(self.worst.get(name, np.inf), float(np.min(margin)))
        previous = self.flags.get(name, np.zeros(self.n_points, dtype=bool))
        self.flags[name] = previous | violated

    def counts(self) -> dict[str, int]:
        return {name: int(np.count_nonzero(flag)) for name, flag in self.flags.items()}


@dataclass(frozen=True, kw_only=True)
class PolytopeReport:
    """Outcome of :func:`check_inner_polytope` (all quantities for ``alpha = 1``).

    Attributes
    ----------
    n_vertices
        Number of vertices of the product of polygons (closed form).
    max_facet_residual
        ``max(H v - h)`` over the vertices: ``<= 0`` (up to rounding) when they lie in the
        polytope.
    min_active_facets
        Smallest number of facets active at a vertex: ``>= nx`` when each is a vertex.
    max_vertex_p_norm
        ``max ||v||_P`` over the vertices: ``<= 1`` when the polytope lies in the ellipsoid.
    max_support_ratio
        Over sampled directions ``c``, the largest ratio of the polytope's support
        ``max {c^T d : H d <= h}`` (linear program) to the ellipsoid's ``sqrt(c^T P^-1 c)``:
        ``<= 1`` when the polytope lies in the ellipsoid.
    max_vertex_lp_gap
        Largest ``|LP support - max_v c^T v|`` relative to the ellipsoid's support: ~0 when the
        closed-form vertex list is complete.
    volume_ratio
        Closed-form volume ratio of :class:`~terminal_sets.ellipsoid.InnerPolytope`.
    volume_ratio_monte_carlo
        Fraction of uniform samples of the ellipsoid inside the polytope.
    monte_carlo_stderr
        Standard error of that fraction, ``sqrt(p (1 - p) / n_samples)``.
    n_samples
        Number of Monte Carlo samples.
    """

    n_vertices: int
    max_facet_residual: float
    min_active_facets: int
    max_vertex_p_norm: float
    max_support_ratio: float
    max_vertex_lp_gap: float
    volume_ratio: float
    volume_ratio_monte_carlo: float
    monte_carlo_stderr: float
    n_samples: int


def check_inner_polytope(P: FloatArray, polytope: InnerPolytope, facets_per_pair: int = 8, *,
                         n_directions: int = 200, n_samples: int = 200_000,
                         seed: int = 0) -> PolytopeReport:
    """Check that ``polytope`` lies in ``||d||_P <= 1`` and measure its volume by Monte Carlo.

    Parameters
    ----------
    P
        Terminal weight, shape (nx, nx).
    polytope
        ``inner_polytope(P, facets_per_pair)``.
    facets_per_pair
        The value it was built with.
    n_directions
        Number of sampled directions of the support-function test.
    n_samples
        Number of Monte Carlo samples, uniform in the ellipsoid.
    seed
        Seed of directions and samples.

    Returns
    -------
    PolytopeReport
        Residuals, support ratios and the two volume ratios.
    """
    H, h = polytope.H, polytope.h
    vertices = inner_polytope_vertices(P, facets_per_pair)
    residual = vertices @ H.T - h
    active = np.count_nonzero(residual > -1e-9, axis=1)
    rng = np.random.default_rng(seed)
    directions = rng.standard_normal((n_directions, P.shape[0]))
    P_inv = np.linalg.inv(P)
    ellipsoid_support = np.sqrt(np.einsum("ni,ij,nj->n", directions, P_inv, directions))
    vertex_support = np.max(directions @ vertices.T, axis=1)
    lp_support = np.array([_lp_support(c, H, h) for c in directions])
    Z = unit_ball_samples(P.shape[0], 2 * n_samples, seed + 2)[:n_samples]
    D = np.linalg.solve(whitening(P), Z.T).T
    fraction = float(np.mean(np.all(h >= D @ H.T, axis=1)))
    return PolytopeReport(
        n_vertices=len(vertices), max_facet_residual=float(np.max(residual)),
        min_active_facets=int(np.min(active)),
        max_vertex_p_norm=float(np.max(p_norm(vertices, P))),
        max_support_ratio=float(np.max(lp_support / ellipsoid_support)),
        max_vertex_lp_gap=float(np.max(np.abs(lp_support - vertex_support) / ellipsoid_support)),
        volume_ratio=polytope.volume_ratio, volume_ratio_monte_carlo=fraction,
        monte_carlo_stderr=float(np.sqrt(fraction * (1.0 - fraction) / n_samples)),
        n_samples=n_samples)


def _lp_support(c: FloatArray, H: FloatArray, h: FloatArray) -> float:
    import scipy.optimize  # on use: its import slows every start-up

    res = scipy.optimize.linprog(-c, A_ub=H, b_ub=h, bounds=(None, None), method="highs")
    if res.status != 0:
        raise RuntimeError(f"support LP failed: {res.message}")
    return float(-res.fun)
