"""RK4 discretization, its exact sensitivities, and nonlinear rollouts.

The discrete map is one classical Runge-Kutta step of length ``h`` under zero-order-hold input,

.. math::

    F(x, u) = x + \\tfrac{h}{6}(k_1 + 2 k_2 + 2 k_3 + k_4),

and its sensitivities ``dF/dx``, ``dF/du`` are the exact Jacobians of that map (chain rule
through the four stages), not a discretization of the continuous Jacobians. The kernels are
compiled with numba (the model's own equations, see :mod:`ltv_mpc.models.base`), batched over the
horizon, and are pure functions of their arguments.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ltv_mpc.errors import DimensionError
from ltv_mpc.models.base import FloatArray, Model

#: Classical RK4 tableau: stage ``s`` is evaluated at ``x + C[s] h k_{s-1}`` and weighted by
#: ``W[s] h / 6`` (``C[0]`` is unused: the first stage is at ``x``).
_RK4_C = (0.0, 0.5, 0.5, 1.0)
_RK4_W = (1.0, 2.0, 2.0, 1.0)


@njit(cache=False)
def _rk4_into(rhs: Any, x: Any, u: Any, p: Any, h: float, out: Any, k: Any, xs: Any) -> None:
    """One RK4 step into ``out``; ``k`` (nx,) and ``xs`` (nx,) are scratch."""
    nx = x.shape[0]
    for i in range(nx):
        out[i] = x[i]
        xs[i] = x[i]
    for s in range(4):
        rhs(xs, u, p, k)
        w = _RK4_W[s] * h / 6.0
        c = _RK4_C[s + 1] * h if s < 3 else 0.0
        for i in range(nx):
            out[i] += w * k[i]
            xs[i] = x[i] + c * k[i]


@njit(cache=False)
def _rk4_step(rhs: Any, x: Any, u: Any, p: Any, h: float, out: Any) -> None:
    _rk4_into(rhs, x, u, p, h, out, np.empty(x.shape[0]), np.empty(x.shape[0]))


@njit(cache=False)
def _rollout(rhs: Any, x0: Any, U: Any, p: Any, h: float, X: Any) -> None:
    nx = x0.shape[0]
    k = np.empty(nx)
    xs = np.empty(nx)
    X[0, :] = x0
    for j in range(U.shape[0]):
        _rk4_into(rhs, X[j], U[j], p, h, X[j + 1], k, xs)


@njit(cache=False)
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


@njit(cache=False)
def _accumulate(k: int, w: float, dkx: Any, dku: Any, Ad: Any, Bd: Any) -> None:
    """``Ad[k] += w dkx``, ``Bd[k] += w dku``."""
    nx = dkx.shape[0]
    nu = dku.shape[1]
    for i in range(nx):
        for j in range(nx):
            Ad[k, i, j] += w * dkx[i, j]
        for j in range(nu):
            Bd[k, i, j] += w * dku[i, j]


@njit(cache=False)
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


_KERNELS: dict[type[Model], tuple[Callable[..., None], Callable[..., None],
                                  Callable[..., None]]] = {}


def _kernels(cls: type[Model]) -> tuple[Callable[..., None], Callable[..., None],
                                         Callable[..., None]]:
    """Per-model kernels (rollout, linearize, both in one pass), the model's equations bound
    at compile time.

    Passing the model's compiled functions as arguments at every call would make numba type
    them at every call (about 0.1 ms per MPC step); closures freeze them once per process.
    """
    if cls in _KERNELS:
        return _KERNELS[cls]
    rhs = cls.rhs_compiled
    jac = cls.jac_compiled

    @njit(cache=False)
    def rollout_kernel(x0: Any, U: Any, p: Any, h: float, X: Any) -> None:
        _rollout(rhs, x0, U, p, h, X)

    @njit(cache=False)
    def linearize_kernel(X: Any, U: Any, p: Any, h: float, Ad: Any, Bd: Any, F: Any) -> None:
        _linearize(rhs, jac, X, U, p, h, Ad, Bd, F, False)

    @njit(cache=False)
    def rollout_linearize_kernel(x0: Any, U: Any, p: Any, h: float, X: Any, Ad: Any, Bd: Any,
                                 F: Any) -> None:
        for i in range(x0.shape[0]):
            X[0, i] = x0[i]
        _linearize(rhs, jac, X, U, p, h, Ad, Bd, F, True)

    _KERNELS[cls] = (rollout_kernel, linearize_kernel, rollout_linearize_kernel)
    return _KERNELS[cls]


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
