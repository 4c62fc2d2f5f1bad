"""RK4 discretization, its exact sensitivities, and nonlinear rollouts.

The discrete map is one classical Runge-Kutta step of length ``h`` under zero-order-hold input,

.. math::

    F(x, u) = x + \\tfrac{h}{6}(k_1 + 2 k_2 + 2 k_3 + k_4),

and its sensitivities ``dF/dx``, ``dF/du`` are the exact Jacobians of that map (chain rule
through the four stages), not a discretization of the continuous Jacobians.

This module holds the project's one RK4 (``_rk4_into``): the MPC's rollouts and
sensitivities, the simulated plant (:func:`rk4_substeps`, with an additive disturbance), the
terminal-set verification (:func:`rk4_batch`, numpy on a batch) and the benchmark's baselines
all step with it. The kernels are compiled with numba, the model's own equations bound into one
generated module per vehicle class whose machine code numba caches on disk
(:mod:`ltv_mpc.models.kernels`); they are batched over the horizon and are pure functions of
their arguments.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from types import ModuleType
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ltv_mpc.errors import DimensionError
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.models.kernels import kernel_module, source_digest

#: Classical RK4 tableau: stage ``s`` is evaluated at ``x + C[s] h k_{s-1}`` and weighted by
#: ``W[s] h / 6`` (``C[0]`` is unused: the first stage is at ``x``).
_RK4_C = (0.0, 0.5, 0.5, 1.0)
_RK4_W = (1.0, 2.0, 2.0, 1.0)


@njit(inline="always")
def _rk4_into(rhs: Any, x: Any, u: Any, p: Any, h: float, w: Any, disturbed: bool, out: Any,
              k: Any, xs: Any) -> None:
    """One RK4 step into ``out``: the one RK4 of the project (module doc).

    With ``disturbed`` the constant ``w`` (nx,) is added to every stage's derivative
    (``xdot = f(x, u) + w``); otherwise ``w`` is not read. ``k`` (nx,) and ``xs`` (nx,) are
    scratch. Written index by index, so that its ``py_func`` also runs on numpy batches whose
    last axis is the batch (:func:`rk4_batch`).
    """
    nx = x.shape[0]
    for i in range(nx):
        out[i] = x[i]
        xs[i] = x[i]
    for s in range(4):
        rhs(xs, u, p, k)
        if disturbed:
            for i in range(nx):
                k[i] += w[i]
        wt = _RK4_W[s] * h / 6.0
        c = _RK4_C[s + 1] * h if s < 3 else 0.0
        for i in range(nx):
            out[i] += wt * k[i]
            xs[i] = x[i] + c * k[i]


#: The one RK4 as a plain Python function, ``rk4_into(rhs, x, u, p, h, w, disturbed, out, k,
#: xs)``: it runs on numpy batches (last axis the batch, :func:`rk4_batch`) and on symbolic
#: vectors (e.g. CasADi's) as well, with ``rhs`` any function of that signature.
rk4_into = getattr(_rk4_into, "py_func", _rk4_into)


@njit(inline="always")
def _rollout(rhs: Any, x0: Any, U: Any, p: Any, h: float, X: Any) -> None:
    nx = x0.shape[0]
    k = np.empty(nx)
    xs = np.empty(nx)
    X[0, :] = x0
    for j in range(U.shape[0]):
        _rk4_into(rhs, X[j], U[j], p, h, k, False, X[j + 1], k, xs)


@njit(inline="always")
def _rk4_substeps(rhs: Any, x0: Any, u: Any, W: Any, disturbed: bool, p: Any, h: float,
                  out: Any) -> None:
    """``W.shape[0]`` RK4 steps of ``h`` from ``x0`` under ``u``, ``W[j]`` added over step j."""
    nx = x0.shape[0]
    x = x0.copy()
    k = np.empty(nx)
    xs = np.empty(nx)
    for i in range(nx):
        out[i] = x[i]
    for j in range(W.shape[0]):
        _rk4_into(rhs, x, u, p, h, W[j], disturbed, out, k, xs)
        for i in range(nx):
            x[i] = out[i]


@njit(inline="always")
def _stage_sens(jac: Any, xs: Any, u: Any, p: Any, c: float, dprev_x: Any, dprev_u: Any,
                dk_x: Any, dk_u: Any, Jx: Any, Ju: Any) -> None:
    """dk/dx = Jx (I + c dprev_x), dk/du = Jx c dprev_u + Ju, Jacobians at (xs, u)."""
    nx = xs.shape[0]
    nu = u.shape[0]
    Jx[:, :] = 0.0
    Ju[:, :] = 0.0
    jac(xs, u, p, Jx, Ju)
    for i in range(nx):
        for j in range(nx):
            dk_x[i, j] = Jx[i, j]
        for j in range(nu):
            dk_u[i, j] = Ju[i, j]
        if c == 0.0:
            continue
        for m in range(nx):
            a = Jx[i, m] * c
            if a == 0.0:
                continue
            for j in range(nx):
                dk_x[i, j] += a * dprev_x[m, j]
            for j in range(nu):
                dk_u[i, j] += a * dprev_u[m, j]


@njit(cache=True)
def _accumulate(k: int, w: float, dkx: Any, dku: Any, Ad: Any, Bd: Any) -> None:
    """``Ad[k] += w dkx``, ``Bd[k] += w dku``."""
    nx = dkx.shape[0]
    nu = dku.shape[1]
    for i in range(nx):
        for j in range(nx):
            Ad[k, i, j] += w * dkx[i, j]
        for j in range(nu):
            Bd[k, i, j] += w * dku[i, j]


@njit(inline="always")
def _linearize(rhs: Any, jac: Any, X: Any, U: Any, p: Any, h: float,
               Ad: Any, Bd: Any, F: Any, roll: bool) -> None:
    """Sensitivities ``Ad, Bd`` and images ``F`` of the RK4 map along ``(X, U)``.

    With ``roll`` the states are the rollout itself: ``X[k + 1] = F[k]`` is written as soon as
    it is known (``X[0]`` given), so one pass gives the rollout and its sensitivities, each
    stage's right-hand side evaluated once (the same operations as :func:`_rollout`, so the same
    states to the last bit).
    """
    N = U.shape[0]
    nx = X.shape[1]
    nu = U.shape[1]
    kv = np.empty(nx)
    xs = np.empty(nx)
    Jx = np.empty((nx, nx))
    Ju = np.empty((nx, nu))
    prev_x = np.empty((nx, nx))
    prev_u = np.empty((nx, nu))
    cur_x = np.empty((nx, nx))
    cur_u = np.empty((nx, nu))
    for k in range(N):
        x = X[k]
        u = U[k]
        for i in range(nx):
            F[k, i] = x[i]
            xs[i] = x[i]
            for j in range(nx):
                Ad[k, i, j] = 0.0
            Ad[k, i, i] = 1.0
            for j in range(nu):
                Bd[k, i, j] = 0.0
        # stage s at xs = x + C[s] h k_{s-1}; its sensitivity by the chain rule through the
        # previous stage's (unused for the first stage, c = 0)
        for s in range(4):
            rhs(xs, u, p, kv)
            _stage_sens(jac, xs, u, p, _RK4_C[s] * h, prev_x, prev_u, cur_x, cur_u, Jx, Ju)
            w = _RK4_W[s] * h / 6.0
            _accumulate(k, w, cur_x, cur_u, Ad, Bd)
            c = _RK4_C[s + 1] * h if s < 3 else 0.0
            for i in range(nx):
                F[k, i] += w * kv[i]
                xs[i] = x[i] + c * kv[i]
            prev_x, cur_x = cur_x, prev_x
            prev_u, cur_u = cur_u, prev_u
        if roll:
            for i in range(nx):
                X[k + 1, i] = F[k, i]


#: The kernels of one vehicle class, written into a generated module per class
#: (:func:`ltv_mpc.models.kernels.kernel_module`) so that numba caches them on disk; ``rhs``
#: and ``jac`` are the vehicle's equations.
KERNEL_SOURCE = """
from numba import njit

from ltv_mpc.discretize import _linearize, _rk4_substeps, _rollout


@njit(cache=True)
def rollout(x0, U, p, h, X):
    _rollout(rhs, x0, U, p, h, X)


@njit(cache=True)
def linearize(X, U, p, h, Ad, Bd, F):
    _linearize(rhs, jac, X, U, p, h, Ad, Bd, F, False)


@njit(cache=True)
def rollout_linearize(x0, U, p, h, X, Ad, Bd, F):
    for i in range(x0.shape[0]):
        X[0, i] = x0[i]
    _linearize(rhs, jac, X, U, p, h, Ad, Bd, F, True)


@njit(cache=True)
def rk4_substeps(x0, u, W, disturbed, p, h, out):
    _rk4_substeps(rhs, x0, u, W, disturbed, p, h, out)
"""


def kernels(cls: type[Model]) -> ModuleType:
    """The compiled kernels of ``cls``: ``rollout``, ``linearize``, ``rollout_linearize`` and
    ``rk4_substeps`` (compiled once per machine, :mod:`ltv_mpc.models.kernels`)."""
    return kernel_module(cls, "discretize", KERNEL_SOURCE, (sys.modules[__name__],))


def _kernels(cls: type[Model]) -> tuple[Callable[..., None], Callable[..., None],
                                         Callable[..., None]]:
    """``(rollout, linearize, rollout_linearize)`` of :func:`kernels`."""
    module = kernels(cls)
    return module.rollout, module.linearize, module.rollout_linearize


def _check(model: Model, name: str, a: FloatArray, width: int) -> FloatArray:
    arr = np.ascontiguousarray(a, dtype=float)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise DimensionError(f"{name}: got shape {arr.shape}, expected (N, {width})")
    return arr


def rk4_step(model: Model, x: FloatArray, u: FloatArray, h: float) -> FloatArray:
    """One RK4 step of ``model`` of length ``h`` seconds from ``x`` under constant ``u``.

    Returns
    -------
    ndarray
        The state after ``h`` seconds, shape (nx,).
    """
    X = rollout(model, x, np.atleast_2d(u), h)
    return X[1]


def rk4_substeps(model: Model, x: FloatArray, u: FloatArray, h: float, substeps: int,
                 W: FloatArray | None = None) -> FloatArray:
    """``substeps`` RK4 steps of ``h`` seconds under constant ``u``, with an additive disturbance.

    Step ``j`` integrates ``xdot = f(x, u) + W[j]`` (the disturbance held over the step). Without
    ``W`` the result equals ``rollout(model, x, [u] * substeps, h)[-1]`` to the last bit.

    Parameters
    ----------
    model
        The vehicle model.
    x
        Initial state, shape (nx,).
    u
        Input held over all steps, shape (nu,).
    h
        Step length, in seconds.
    substeps
        Number of steps, >= 1.
    W
        Disturbance per step, shape (substeps, nx), in the unit of ``xdot``; ``None`` for none.

    Returns
    -------
    ndarray
        The state after ``substeps * h`` seconds, shape (nx,).
    """
    x = np.ascontiguousarray(x, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    if x.shape != (model.nx,) or u.shape != (model.nu,):
        raise DimensionError(f"x, u: got shapes {x.shape}, {u.shape}, expected ({model.nx},), "
                             f"({model.nu},)")
    disturbed = W is not None
    W = (np.zeros((substeps, model.nx)) if W is None
         else np.ascontiguousarray(W, dtype=float))
    if W.shape != (substeps, model.nx):
        raise DimensionError(f"W: got shape {W.shape}, expected ({substeps}, {model.nx})")
    out = np.empty(model.nx)
    kernels(type(model)).rk4_substeps(x, u, W, disturbed, model.parameter_vector(), float(h),
                                      out)
    return out


def rk4_batch(field: Callable[[FloatArray], FloatArray], X: FloatArray,
              h: float) -> FloatArray:
    """One RK4 step of ``xdot = field(x)`` for a batch of states, in numpy.

    The same RK4 as the compiled kernels (the same operations in the same order), run on a
    batch: for closed loops such as ``u = u_bar + K (x - x_bar)`` evaluated at every stage.

    Parameters
    ----------
    field
        Vector field on a batch, shape (n, nx) -> (n, nx).
    X
        States, shape (n, nx).
    h
        Step length, in seconds.

    Returns
    -------
    ndarray
        The states after ``h`` seconds, shape (n, nx).
    """
    Xt = np.array(X, dtype=float).T  # batch on the last axis, as the kernels index it

    def rhs(xs: FloatArray, u: Any, p: Any, k: FloatArray) -> None:
        k[...] = field(xs.T).T

    out = np.empty_like(Xt)
    rk4_into(rhs, Xt, None, None, float(h), None, False, out, np.empty_like(Xt),
                      np.empty_like(Xt))
    return np.ascontiguousarray(out.T)


def rollout(model: Model, x0: FloatArray, U: FloatArray, h: float,
            out: FloatArray | None = None) -> FloatArray:
    """Roll the nonlinear discrete model out from ``x0`` under the inputs ``U``.

    Parameters
    ----------
    model
        The vehicle model.
    x0
        Initial state, shape (nx,).
    U
        Inputs, shape (N, nu), held constant over each step.
    h
        Step length, in seconds.
    out
        Optional preallocated result, shape (N + 1, nx).

    Returns
    -------
    ndarray
        States ``x_0 .. x_N``, shape (N + 1, nx).
    """
    U = _check(model, "U", U, model.nu)
    x0 = np.ascontiguousarray(x0, dtype=float)
    if x0.shape != (model.nx,):
        raise DimensionError(f"x0: got shape {x0.shape}, expected ({model.nx},)")
    X = np.empty((U.shape[0] + 1, model.nx)) if out is None else out
    _kernels(type(model))[0](x0, U, model.parameter_vector(), float(h), X)
    return X


def linearize(model: Model, X: FloatArray, U: FloatArray, h: float,
              out: tuple[FloatArray, FloatArray, FloatArray] | None = None,
              ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact RK4 sensitivities along a trajectory, giving ``x+ = A_k x + B_k u + c_k``.

    Parameters
    ----------
    model
        The vehicle model.
    X
        Linearization states, shape (N + 1, nx) or (N, nx); only the first N are used.
    U
        Linearization inputs, shape (N, nu).
    h
        Step length, in seconds.
    out
        Optional preallocated ``(A, B, F)`` of shapes (N, nx, nx), (N, nx, nu), (N, nx).

    Returns
    -------
    A : ndarray
        ``dF/dx`` at each stage, shape (N, nx, nx).
    B : ndarray
        ``dF/du`` at each stage, shape (N, nx, nu).
    F : ndarray
        The RK4 map ``F(X_k, U_k)``, shape (N, nx); the affine term is
        ``c_k = F_k - A_k X_k - B_k U_k``.
    """
    U = _check(model, "U", U, model.nu)
    X = _check(model, "X", X, model.nx)
    N = U.shape[0]
    if X.shape[0] < N:
        raise DimensionError(f"X: got {X.shape[0]} states, expected at least {N}")
    if out is None:
        out = (np.empty((N, model.nx, model.nx)), np.empty((N, model.nx, model.nu)),
               np.empty((N, model.nx)))
    _kernels(type(model))[1](X, U, model.parameter_vector(), float(h), *out)
    return out


def sensitivity_pattern(model: Model, *, samples: int = 16,
                        seed: int = 0) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
    """Structural non-zeros of the RK4 sensitivities ``dF/dx`` and ``dF/du``.

    The continuous Jacobian patterns ``S_x``, ``S_u`` are the union of non-zeros at random
    points inside the bounds (an entry that is not identically zero is non-zero at a random
    point with probability one); the chain rule through the four RK4 stages then gives
    ``pattern(dF/dx) = pattern(I + S_x + S_x^2 + S_x^3 + S_x^4)`` and
    ``pattern(dF/du) = pattern((I + S_x + S_x^2 + S_x^3) S_u)``. The QP stores only these
    entries, which keeps its KKT matrix, and so every factorization, small.
    """
    rng = np.random.default_rng(seed)
    lo = np.where(np.isfinite(model.x_lower), model.x_lower, -3.0)
    hi = np.where(np.isfinite(model.x_upper), model.x_upper, 3.0)
    X = rng.uniform(0.9 * lo, 0.9 * hi, size=(samples, model.nx))
    U = rng.uniform(0.9 * model.u_lower, 0.9 * model.u_upper, size=(samples, model.nu))
    Jx, Ju = model.jacobians(X, U)
    Sx = np.any(Jx != 0, axis=0).astype(np.int64)
    Su = np.any(Ju != 0, axis=0).astype(np.int64)
    eye = np.eye(model.nx, dtype=np.int64)
    series = eye.copy()
    power = eye.copy()
    for _ in range(3):
        power = np.minimum(power @ Sx, 1)
        series = np.minimum(series + power, 1)
    mask_B = (series @ Su) > 0
    mask_A = np.minimum(series + np.minimum(power @ Sx, 1), 1) > 0
    return mask_A, mask_B


def unstabilizable_modes(A: FloatArray, B: FloatArray, *,
                         tol: float = 1e-9) -> NDArray[np.complex128]:
    """Eigenvalues of the modes of ``x+ = A x + B u`` that the inputs cannot reach and that do
    not decay: empty exactly when the discrete-time pair is stabilizable.

    Equivalent to the PBH test (``rank [lambda I - A, B] < n`` for some ``|lambda| >= 1``), but
    computed through the Kalman decomposition, which stays reliable at the repeated eigenvalue
    1 of chains of integrators (where computed eigenvalues, and so a PBH test at them, are off
    by ``eps^(1/k)``): an orthonormal basis ``Q`` of the controllable subspace
    ``span [B, A B, ..., A^(n-1) B]`` is built block by block, each block orthogonalised against
    the previous ones; the uncontrollable part is ``A`` restricted to the orthogonal complement
    ``Q_perp``, ``Q_perp^T A Q_perp``, and its eigenvalues of modulus ``>= 1 - tol`` are
    returned. Marginal modes (``|lambda| = 1``, e.g. the lateral position of a unicycle at rest)
    count as not stabilizable: no terminal ingredients exist for them.

    Parameters
    ----------
    A, B
        The discrete-time pair, shapes (nx, nx) and (nx, nu).
    tol
        Relative rank tolerance (singular values below ``tol * max(1, ||A||, ||B||)`` are zero)
        and margin on the unit circle.

    Returns
    -------
    ndarray
        The offending eigenvalues, complex, shape (k,).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or B.ndim != 2 or B.shape[0] != n:
        raise DimensionError(f"A, B: got shapes {A.shape}, {B.shape}, expected (n, n), (n, m)")
    threshold = tol * max(1.0, float(np.linalg.norm(A, 2)), float(np.linalg.norm(B, 2)))
    basis = np.zeros((n, 0))
    block = B
    while basis.shape[1] < n:
        for _ in range(2):  # twice is enough (Gram-Schmidt re-orthogonalisation)
            block = block - basis @ (basis.T @ block)
        left, sigma, _ = np.linalg.svd(block, full_matrices=False)
        new = left[:, sigma > threshold]
        if new.shape[1] == 0:
            break
        basis = np.hstack([basis, new])
        block = A @ new
    if basis.shape[1] >= n:
        return np.empty(0, dtype=complex)
    complement = np.linalg.svd(basis, full_matrices=True)[0][:, basis.shape[1]:]
    lam = np.linalg.eigvals(complement.T @ A @ complement).astype(complex)
    return lam[np.abs(lam) >= 1.0 - tol]


def linearization_stabilizable(model: Model, x_bar: FloatArray, u_bar: FloatArray, dt: float,
                               *, tol: float = 1e-9) -> bool:
    """Whether the RK4 linearization of ``model`` at ``(x_bar, u_bar)`` is stabilizable.

    The pair is the exact sensitivity ``(dF/dx, dF/du)`` of one RK4 step of ``dt`` seconds
    (:func:`linearize`), the pair the MPC predicts with; the test is
    :func:`unstabilizable_modes`. Terminal ingredients (an LQR gain, a Riccati or Lyapunov
    weight) exist only when this is true.

    Parameters
    ----------
    model
        The vehicle model.
    x_bar, u_bar
        The steady state, shapes (nx,) and (nu,).
    dt
        Sampling period, in seconds.
    tol
        As in :func:`unstabilizable_modes`.
    """
    X = np.asarray(x_bar, dtype=float).reshape(1, -1)
    U = np.asarray(u_bar, dtype=float).reshape(1, -1)
    A, B, _ = linearize(model, X, U, dt)
    return unstabilizable_modes(A[0], B[0], tol=tol).size == 0


source_digest(sys.modules[__name__])  # the kernels' cache key reads this source now (kernels.py)
