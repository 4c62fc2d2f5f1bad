"""Radii of the terminal set: the constraint radius ``r1`` and the decrease radius ``alpha_bar``.

With ``d = x - x_bar``, the local feedback ``u = u_bar + K d`` and the closed-loop Jacobian
``A_K = A + B K``, the nonlinear remainder is

.. math::

    \\varphi(d) = f(\\bar x + d, \\bar u + K d) - A_K d .

``P`` solves ``(A_K + kappa I)^T P + P (A_K + kappa I) = -Q^*`` with ``Q^* = Q + K^T R K``, so
along the closed loop ``V_f = d^T P d`` obeys

.. math::

    \\dot V_f = -d^T Q^* d - 2 \\kappa\\, d^T P d + 2 d^T P \\varphi(d).

Two decrease conditions are offered (``variant``):

``"full"`` (Chen and Allgower 1998), ``dV_f/dt <= -||d||_{Q^*}^2``, i.e.
    ``g(d) = d^T P phi(d) - kappa d^T P d <= 0``;
``"half"`` (the paper's Lemma 1), ``dV_f/dt <= -1/2 ||d||_{Q^*}^2``, i.e.
    ``g(d) = d^T P phi(d) - kappa d^T P d - 1/4 d^T Q^* d <= 0``.

Both read ``g(d) = d^T P phi(d) - d^T M d`` with ``M = kappa P`` or ``M = kappa P + Q^*/4``.
``alpha_bar`` is the largest ``r <= r1`` with ``max_{||d||_P <= r} g(d) / ||d||_P^2 <= 0``,
found by bisection on ``r``; the maximum at each ``r`` comes from a seeded batch of samples
in the ball followed by multistart SLSQP from the best of them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ltv_mpc.models.base import FloatArray, Model
from terminal_sets.ellipsoid import whitening

VARIANTS = ("full", "half")
N_SAMPLES = 4096
BISECTION_RTOL = 1e-5


@dataclass(frozen=True, kw_only=True)
class ConstraintRadius:
    """Largest P-norm radius allowed by one constraint.

    Attributes
    ----------
    name
        Readable name: ``"|omega|"`` for a state bound, ``"theta_cmd"`` for an input bound,
        the norm constraint's own name (``"speed"``) otherwise.
    radius
        Largest ``r`` such that the constraint holds on ``{d : ||d||_P <= r}`` (P-norm radius).
    """

    name: str
    radius: float


def linear_row_radius(c: FloatArray, b: float, P_inv: FloatArray) -> float:
    """Largest ``r`` with ``c^T d <= b`` on ``||d||_P <= r``: ``b / sqrt(c^T P^-1 c)``.

    Parameters
    ----------
    c
        Row of the constraint, shape (nx,).
    b
        Slack of the constraint at the centre (bound minus value at ``d = 0``).
    P_inv
        Inverse of the terminal weight, shape (nx, nx).
    """
    spread = float(np.sqrt(max(float(c @ P_inv @ c), 0.0)))
    if spread == 0.0:
        return float(np.inf)
    return max(b, 0.0) / spread


def constraint_radii(model: Model, K: FloatArray, P: FloatArray) -> tuple[ConstraintRadius, ...]:
    """Radius allowed by every state, input and norm constraint, at the steady state of theta = 0.

    Box rows of the states (row ``e_i``) and of the inputs (row ``K_j`` of the feedback) use
    :func:`linear_row_radius` on each side and keep the smaller; a norm constraint
    ``||S x|| <= bound`` uses ``(bound - ||S x_bar||) / sqrt(lambda_max(S P^-1 S^T))``, exact when
    ``S x_bar = 0`` (both our models) and conservative otherwise.

    Parameters
    ----------
    model
        The vehicle model.
    K
        Local feedback, shape (nu, nx).
    P
        Terminal weight, shape (nx, nx).

    Returns
    -------
    tuple of ConstraintRadius
        One entry per bounded state, per input and per norm constraint.
    """
    x_bar, u_bar = model.steady_state(np.zeros(3))
    P_inv = np.asarray(np.linalg.inv(P), dtype=np.float64)
    radii: list[ConstraintRadius] = []
    eye = np.eye(model.nx)
    for i, name in enumerate(model.state_names):
        r = _box_radius(eye[i], x_bar[i], model.x_lower[i], model.x_upper[i], P_inv)
        if np.isfinite(r):
            radii.append(ConstraintRadius(name=f"|{name}|", radius=r))
    for j, name in enumerate(model.input_names):
        r = _box_radius(K[j], u_bar[j], model.u_lower[j], model.u_upper[j], P_inv)
        if np.isfinite(r):
            radii.append(ConstraintRadius(name=name, radius=r))
    for cons in model.norm_constraints:
        idx = list(cons.indices)
        spread = float(np.sqrt(np.max(np.linalg.eigvalsh(P_inv[np.ix_(idx, idx)]))))
        slack = cons.bound - float(np.linalg.norm(x_bar[idx]))
        radii.append(ConstraintRadius(name=cons.name, radius=max(slack, 0.0) / spread))
    return tuple(radii)


def _box_radius(c: FloatArray, centre: float, lower: float, upper: float,
                P_inv: FloatArray) -> float:
    r_up = linear_row_radius(c, upper - centre, P_inv) if np.isfinite(upper) else np.inf
    r_lo = linear_row_radius(-c, centre - lower, P_inv) if np.isfinite(lower) else np.inf
    return float(min(r_up, r_lo))


def r1_radius(radii: tuple[ConstraintRadius, ...]) -> ConstraintRadius:
    """The binding entry of :func:`constraint_radii` (smallest radius; first one on ties)."""
    return min(radii, key=lambda entry: entry.radius)


@dataclass(frozen=True, kw_only=True)
class DecreaseProblem:
    """The normalized decrease function ``h(d) = g(d) / ||d||_P^2`` of one agent.

    Attributes
    ----------
    model
        The vehicle model.
    x_bar, u_bar
        Steady state and input, shapes (nx,), (nu,).
    K
        Local feedback, shape (nu, nx).
    P
        Terminal weight, shape (nx, nx).
    A_K
        Closed-loop Jacobian ``A + B K`` at the steady state, shape (nx, nx).
    M
        Quadratic part of ``g``: ``kappa P`` (``"full"``) or ``kappa P + Q^*/4`` (``"half"``),
        shape (nx, nx).
    """

    model: Model
    x_bar: FloatArray
    u_bar: FloatArray
    K: FloatArray
    P: FloatArray
    A_K: FloatArray
    M: FloatArray

    def values(self, d: FloatArray) -> FloatArray:
        """``h(d)`` for a batch of deviations ``d``, shape (n, nx) -> (n,)."""
        u = self.u_bar + d @ self.K.T
        phi = self.model.f(self.x_bar + d, u) - d @ self.A_K.T
        g = np.einsum("ni,ij,nj->n", d, self.P, phi) - np.einsum("ni,ij,nj->n", d, self.M, d)
        return g / np.einsum("ni,ij,nj->n", d, self.P, d)

    def value_and_gradient(self, d: FloatArray) -> tuple[float, FloatArray]:
        """``h(d)`` and its gradient for one deviation ``d``, shape (nx,)."""
        x = self.x_bar + d
        u = self.u_bar + self.K @ d
        phi = self.model.f(x, u) - self.A_K @ d
        A, B = self.model.jacobians(x, u)
        J = A + B @ self.K - self.A_K
        Pd = self.P @ d
        q = float(d @ Pd)
        g = float(d @ self.P @ phi - d @ self.M @ d)
        grad_g = self.P @ phi + J.T @ Pd - 2.0 * self.M @ d
        h = g / q
        return h, (grad_g - 2.0 * h * Pd) / q


def decrease_problem(model: Model, K: FloatArray, P: FloatArray, Q: FloatArray, R: FloatArray,
                     kappa: float, variant: str) -> DecreaseProblem:
    """Build the :class:`DecreaseProblem` of ``variant`` (``"full"`` or ``"half"``)."""
    x_bar, u_bar = model.steady_state(np.zeros(3))
    A, B = model.jacobians(x_bar, u_bar)
    M = kappa * P
    if variant == "half":
        M = M + 0.25 * (Q + K.T @ R @ K)
    return DecreaseProblem(model=model, x_bar=x_bar, u_bar=u_bar, K=K, P=P, A_K=A + B @ K, M=M)


@dataclass(frozen=True, kw_only=True)
class DecreaseMaximum:
    """Result of :func:`max_decrease`.

    Attributes
    ----------
    radius
        P-norm radius of the ball searched.
    value
        Largest ``h(d)`` found on the ball; the decrease condition holds when ``<= 0``.
    argmax
        Deviation ``d`` attaining it, shape (nx,).
    """

    radius: float
    value: float
    argmax: FloatArray


def unit_ball_samples(nx: int, n_samples: int, seed: int) -> FloatArray:
    """Seeded points of the unit ball, shape (n_samples, nx): half on the sphere, half inside.

    Inner points have radii ``U^(1/nx)`` (uniform in volume).
    """
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((n_samples, nx))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    n_inner = n_samples // 2
    z[:n_inner] *= rng.random((n_inner, 1)) ** (1.0 / nx)
    return z


def max_decrease(problem: DecreaseProblem, radius: float, *, seed: int = 0,
                 n_starts: int = 16, n_samples: int = N_SAMPLES) -> DecreaseMaximum:
    """Largest ``h(d)`` over ``||d||_P <= radius`` (seeded samples, then multistart SLSQP).

    The search runs in whitened coordinates ``z = W d`` (``W^T W = P``), on
    ``(10^-3 radius)^2 <= ||z||^2 <= radius^2``; ``h`` tends to the negative constant
    ``-lambda`` of the quadratic part as ``d -> 0``, so the small hole loses nothing.

    Parameters
    ----------
    problem
        The decrease function.
    radius
        P-norm radius of the ball, positive.
    seed
        Seed of the sample points (the same directions for every radius).
    n_starts
        Number of local searches, started from the best samples.
    n_samples
        Number of sample points.

    Returns
    -------
    DecreaseMaximum
        The maximum found and where.
    """
    W = whitening(problem.P)
    W_inv = scipy.linalg.solve_triangular(W, np.eye(W.shape[0]), lower=False)
    Z = radius * unit_ball_samples(W.shape[0], n_samples, seed)
    h = problem.values(Z @ W_inv.T)
    order = np.argsort(h)[::-1]
    best_value, best_d = float(h[order[0]]), Z[order[0]] @ W_inv.T
    r_min2 = (1e-3 * radius) ** 2

    from scipy.optimize import minimize  # on use (a cache miss): its import slows start-up

    def objective(z: FloatArray) -> tuple[float, FloatArray]:
        value, grad = problem.value_and_gradient(W_inv @ z)
        return -value, -(W_inv.T @ grad)

    constraints = [
        {"type": "ineq", "fun": lambda z: radius**2 - z @ z, "jac": lambda z: -2.0 * z},
        {"type": "ineq", "fun": lambda z: z @ z - r_min2, "jac": lambda z: 2.0 * z},
    ]
    for k in order[:n_starts]:
        res = minimize(objective, Z[k], jac=True, method="SLSQP",
                                      constraints=constraints,
                                      options={"maxiter": 200, "ftol": 1e-12})
        z = res.x * min(1.0, radius / max(float(np.linalg.norm(res.x)), 1e-300))
        value = float(problem.values((W_inv @ z)[None, :])[0])
        if value > best_value:
            best_value, best_d = value, W_inv @ z
    return DecreaseMaximum(radius=radius, value=best_value, argmax=best_d)


def alpha_bar_bisection(problem: DecreaseProblem, r1: float, *, seed: int = 0,
                        n_starts: int = 16) -> tuple[float, DecreaseMaximum]:
    """Largest ``r <= r1`` whose ball passes :func:`max_decrease` (bisection, rtol 1e-5).

    Returns
    -------
    alpha_bar : float
        The radius, P-norm (``alpha_bar = r1`` when the decrease condition holds on all of it).
    maximum : DecreaseMaximum
        The decrease maximum on the ball of radius ``alpha_bar`` (value ``-inf`` if no positive
        radius passed).
    """
    none = DecreaseMaximum(radius=0.0, value=-np.inf, argmax=np.zeros(problem.P.shape[0]))
    if r1 <= 0.0:
        return 0.0, none
    at_r1 = max_decrease(problem, r1, seed=seed, n_starts=n_starts)
    if at_r1.value <= 0.0:
        return r1, at_r1
    lo, hi, best = 0.0, r1, none
    while hi - lo > BISECTION_RTOL * r1:
        mid = 0.5 * (lo + hi)
        trial = max_decrease(problem, mid, seed=seed, n_starts=n_starts)
        if trial.value <= 0.0:
            lo, best = mid, trial
        else:
            hi = mid
    return lo, best
