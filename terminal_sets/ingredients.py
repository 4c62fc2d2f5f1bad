"""Terminal ingredients of Chen and Allgower (1998): local feedback K, weight P, rate kappa.

For a model linearized at its steady state (both our models are translation-invariant, so one
set serves every theta), ``xdot = A x + B u``:

1. ``K`` from LQR with the stage weights (python-control), sign convention ``u = K (x - x_bar)``;
2. ``kappa`` in ``[0, -max Re eig(A + B K))``;
3. ``P`` from ``(A_K + kappa I)^T P + P (A_K + kappa I) = -(Q + K^T R K)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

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


class Stabilizability(NamedTuple):
    """Outcome of :func:`stabilizability`: whether the pair is stabilizable, and why not."""

    stabilizable: bool
    reason: str


def pbh_stabilizable(A: FloatArray, B: FloatArray, *, discrete: bool,
                     tol: float = 1e-9) -> tuple[bool, complex | None]:
    """PBH rank test: ``rank [lambda I - A, B] = n`` at every eigenvalue that is not stable.

    Unstable means ``|lambda| >= 1`` for a discrete-time pair, ``Re lambda >= 0`` for a
    continuous-time one (the marginal ones included: they need feedback too).

    Returns
    -------
    tuple
        Whether the pair is stabilizable, and the first eigenvalue whose mode the inputs cannot
        reach (``None`` when stabilizable).
    """
    n = A.shape[0]
    scale = max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)))
    for lam in np.linalg.eigvals(A):
        unstable = abs(lam) >= 1.0 - tol if discrete else lam.real >= -tol
        if not unstable:
            continue
        M = np.hstack([lam * np.eye(n) - A, B.astype(complex)])
        if np.linalg.svd(M, compute_uv=False)[-1] <= tol * scale * n:
            return False, complex(lam)
    return True, None


def zero_order_hold(A: FloatArray, B: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """Discretize ``xdot = A x + B u`` with a zero-order hold of ``dt`` seconds."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(dt * M)
    return E[:n, :n], E[:n, n:]


def stabilizability(model: Model, dt: float | None = None) -> Stabilizability:
    """Whether the linearization of ``model`` at its steady state (theta = 0) is stabilizable.

    With ``dt`` the PBH test runs on the sampled pair (zero-order hold of ``dt`` seconds, the
    pair the MPC sees to within the RK4 error), otherwise on the continuous-time pair. Terminal
    ingredients (an LQR gain, a Lyapunov weight) exist only for a stabilizable pair.
    """
    A, B = steady_state_linearization(model)
    if dt is not None:
        A, B = zero_order_hold(A, B, dt)
    ok, lam = pbh_stabilizable(A, B, discrete=dt is not None)
    if ok:
        return Stabilizability(True, "")
    where = "sampled " if dt is not None else ""
    return Stabilizability(False, f"the {where}linearization of {model.kind} at rest is not "
                                  f"stabilizable (its mode at eigenvalue {lam.real:.6g} is "
                                  "out of reach of the inputs)" if lam is not None else "")


def lqr_gain(model: Model, Q: FloatArray, R: FloatArray) -> FloatArray:
    """LQR gain with the convention ``u = K (x - x_bar)`` (python-control's ``-K``)."""
    A, B = steady_state_linearization(model)
    import control  # on use: its import costs seconds, and cached ingredients never need it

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
    import control  # on use, as in lqr_gain

    K, P, _ = control.dlqr(Ad[0], Bd[0], dt * Q, dt * R)
    return np.asarray(P, dtype=float), -np.asarray(K, dtype=float)
