"""Terminal ingredients of Chen and Allgower (1998): local feedback K, weight P, rate kappa.

For a model linearized at its steady state (both our models are translation-invariant, so one
set serves every theta), ``xdot = A x + B u``:

1. ``K`` from LQR with the stage weights (python-control), sign convention ``u = K (x - x_bar)``;
2. ``kappa`` in ``[0, -max Re eig(A + B K))``;
3. ``P`` from ``(A_K + kappa I)^T P + P (A_K + kappa I) = -(Q + K^T R K)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import control
import numpy as np
import scipy.linalg

from ltv_mpc.errors import ConfigError, bad_value
from ltv_mpc.models.base import FloatArray, Model


@dataclass(frozen=True, kw_only=True)
class TerminalIngredients:
    """Terminal cost, local feedback and terminal-set radius of one agent.

    Attributes
    ----------
    kind
        Model kind (``"quadcopter"``, ``"boat"``).
    K
        Local feedback, shape (nu, nx): ``u = u_bar + K (x - x_bar)``.
    P
        Terminal weight, shape (nx, nx), symmetric positive definite.
    kappa
        Decay rate used in the Lyapunov equation, 1/s.
    kappa_bound
        ``-max Re eig(A + B K)``: kappa must lie in ``[0, kappa_bound)``.
    r1
        Largest radius whose ellipsoid satisfies the state constraints and whose feedback
        satisfies the input constraints (P-norm radius).
    alpha_bar
        Largest radius ``<= r1`` on which the decrease condition holds (P-norm radius; the
        terminal set is ``V_f <= alpha_bar^2``).
    binding_constraint
        What limits ``alpha_bar``: a constraint name, or ``"decrease"`` for the nonlinearity.
    margins
        Check margins (name to value), e.g. the worst decrease margin at ``alpha_bar``.
    """

    kind: str
    K: FloatArray
    P: FloatArray
    kappa: float
    kappa_bound: float
    r1: float
    alpha_bar: float
    binding_constraint: str
    margins: dict[str, float] = field(default_factory=dict)


def steady_state_linearization(model: Model) -> tuple[FloatArray, FloatArray]:
    """Continuous-time ``(A, B)`` of ``model`` at its steady state for ``theta = 0``."""
    x_bar, u_bar = model.steady_state(np.zeros(3))
    A, B = model.jacobians(x_bar, u_bar)
    return A, B


def lqr_gain(model: Model, Q: FloatArray, R: FloatArray) -> FloatArray:
    """LQR gain with the convention ``u = K (x - x_bar)`` (python-control's ``-K``)."""
    A, B = steady_state_linearization(model)
    K, _, _ = control.lqr(A, B, Q, R)
    return -np.asarray(K, dtype=float)


def kappa_bound(A: FloatArray, B: FloatArray, K: FloatArray) -> float:
    """``-max Re eig(A + B K)``; positive when ``A + B K`` is Hurwitz."""
    return float(-np.max(np.linalg.eigvals(A + B @ K).real))


def lyapunov_weight(A: FloatArray, B: FloatArray, K: FloatArray, Q: FloatArray, R: FloatArray,
                    kappa: float) -> FloatArray:
    """Solve ``(A_K + kappa I)^T P + P (A_K + kappa I) = -(Q + K^T R K)`` for ``P``."""
    bound = kappa_bound(A, B, K)
    if not (0.0 <= kappa < bound):
        raise bad_value("kappa", kappa, f"a value in [0, {bound:.6g})")
    AK = A + B @ K + kappa * np.eye(A.shape[0])
    P = scipy.linalg.solve_continuous_lyapunov(AK.T, -(Q + K.T @ R @ K))
    P = 0.5 * (P + P.T)
    if np.min(np.linalg.eigvalsh(P)) <= 0:
        raise ConfigError("terminal weight P is not positive definite; check Q and R")
    return P


def discrete_riccati_weight(model: Model, Q: FloatArray, R: FloatArray,
                            dt: float) -> tuple[FloatArray, FloatArray]:
    """Discrete LQR ``(P, K)`` of the RK4 map at the steady state, with weights ``dt Q, dt R``.

    ``P`` is the infinite-horizon cost-to-go of the sampled stage cost ``dt (x'Qx + u'Ru)``
    (python-control ``dlqr``), the terminal weight that makes the unconstrained linear MPC equal
    to LQR. ``K`` follows ``u = K (x - x_bar)``.
    """
    from ltv_mpc.discretize import linearize

    x_bar, u_bar = model.steady_state(np.zeros(3))
    Ad, Bd, _ = linearize(model, x_bar[None, :], u_bar[None, :], dt)
    K, P, _ = control.dlqr(Ad[0], Bd[0], dt * Q, dt * R)
    return np.asarray(P, dtype=float), -np.asarray(K, dtype=float)
