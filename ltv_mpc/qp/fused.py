"""The real-time step's numeric work in three compiled calls: linearize, assemble, read.

:meth:`ltv_mpc.MPC.solve` spends most of a warm step outside the solver when every phase is a
handful of small numpy calls (each costs microseconds of interpreter overhead, whatever its
size). Here the same mathematics is written once, index by index, and compiled with numba:

* :meth:`StepWriter.linearize`: rolls the shifted plan out on the nonlinear RK4 model from the
  measured state and takes the exact RK4 sensitivities along it, in one pass (each RK4 stage's
  right-hand side evaluated once);
* :meth:`StepWriter.assemble`: writes the affine LTV dynamics, the initial state, the linear
  cost and the trust-region input bounds into the fixed pattern (``A.data``, ``q``, ``l``,
  ``u``), plus the primal warm start;
* :meth:`StepWriter.read_plan` (predict): unpacks the plan, projects its inputs on U, rolls
  them out on the nonlinear model, and returns the prediction gap, the paper's cost of the
  rollout and the terminal distances.

They are pure functions of their arguments (they write only into the arrays they are given) and
are checked against the numpy reference path (:mod:`ltv_mpc.qp.assemble`,
:func:`ltv_mpc.discretize.linearize`) in ``tests/test_fused.py``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit

from ltv_mpc import discretize
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.models.kernels import kernel_module, source_digest
from ltv_mpc.qp.layout import QPLayout


@njit(cache=True)
def _write(x0: Any, U_ref: Any, X_ref: Any, Ad: Any,
           Bd: Any, F: Any, A_data: Any, pos_Ad: Any, ai: Any, aj: Any, pos_Bd: Any, bi: Any,
           bj: Any, q: Any, lo: Any, hi: Any, z: Any, rows_init: Any, rows_dyn: Any,
           rows_ubox: Any, x_cols: Any, u_cols: Any, s_col: int, Q: Any, R: Any, Pt: Any,
           dt: float, x_bar: Any, u_bar: Any, proximal: float, slack_linear: float,
           u_lower: Any, u_upper: Any, trust: Any) -> None:
    N = U_ref.shape[0]
    nx = x0.shape[0]
    nu = U_ref.shape[1]
    n_a = ai.shape[0]
    n_b = bi.shape[0]
    for i in range(nx):
        lo[rows_init[i]] = x0[i]
        hi[rows_init[i]] = x0[i]
    # stage cost gradients of the deviations from (x_bar, u_bar)
    gx = np.zeros(nx)
    gN = np.zeros(nx)
    gu = np.zeros(nu)
    for i in range(nx):
        for j in range(nx):
            gx[i] -= 2.0 * dt * Q[i, j] * x_bar[j]
            gN[i] -= 2.0 * Pt[i, j] * x_bar[j]
    for i in range(nu):
        for j in range(nu):
            gu[i] -= 2.0 * dt * R[i, j] * u_bar[j]
    for k in range(N):
        for e in range(n_a):
            A_data[pos_Ad[k, e]] = -Ad[k, ai[e], aj[e]]
        for e in range(n_b):
            A_data[pos_Bd[k, e]] = -Bd[k, bi[e], bj[e]]
        for i in range(nx):
            c = F[k, i]
            for j in range(nx):
                c -= Ad[k, i, j] * X_ref[k, j]
            for j in range(nu):
                c -= Bd[k, i, j] * U_ref[k, j]
            lo[rows_dyn[k, i]] = c
            hi[rows_dyn[k, i]] = c
            q[x_cols[k, i]] = gx[i]
            z[x_cols[k, i]] = X_ref[k, i]
        for i in range(nu):
            uk = U_ref[k, i]
            q[u_cols[k, i]] = gu[i] - 2.0 * proximal * uk
            z[u_cols[k, i]] = uk
            centre = min(max(uk, u_lower[i]), u_upper[i])
            lo[rows_ubox[k, i]] = max(u_lower[i], centre - trust[i])
            hi[rows_ubox[k, i]] = min(u_upper[i], centre + trust[i])
    for i in range(nx):
        q[x_cols[N, i]] = gN[i]
        z[x_cols[N, i]] = X_ref[N, i]
    q[s_col] = slack_linear
    z[s_col] = 0.0


@njit(cache=True)
def _unpack(z: Any, x_cols: Any, u_cols: Any, U_ref: Any, u_lower: Any, u_upper: Any,
            u_range: Any, X: Any, U: Any) -> float:
    N = U.shape[0]
    nx = X.shape[1]
    nu = U.shape[1]
    step = 0.0
    for k in range(N + 1):
        for i in range(nx):
            X[k, i] = z[x_cols[k, i]]
    for k in range(N):
        for i in range(nu):
            v = min(max(z[u_cols[k, i]], u_lower[i]), u_upper[i])
            U[k, i] = v
            step = max(step, abs(v - U_ref[k, i]) / u_range[i])
    return step


@njit(cache=True)
def _summary(z: Any, C: Any, Q: Any, R: Any, Pt: Any, dt: float, x_bar: Any, u_bar: Any,
             X: Any, U: Any, X_nom: Any, Y: Any, Y_nom: Any, step: float, out: Any) -> None:
    N = U.shape[0]
    nx = X.shape[1]
    nu = U.shape[1]
    ny = C.shape[0]
    gap = 0.0
    cost = 0.0
    d = np.empty(nx)
    for k in range(N + 1):
        g2 = 0.0
        for r in range(ny):
            y = 0.0
            yn = 0.0
            for i in range(nx):
                y += C[r, i] * X[k, i]
                yn += C[r, i] * X_nom[k, i]
            Y[k, r] = y
            Y_nom[k, r] = yn
            g2 += (y - yn) ** 2
        gap = max(gap, np.sqrt(g2))
        if k < N:
            for i in range(nx):
                d[i] = X_nom[k, i] - x_bar[i]
            for i in range(nx):
                for j in range(nx):
                    cost += dt * d[i] * Q[i, j] * d[j]
            for i in range(nu):
                for j in range(nu):
                    cost += dt * (U[k, i] - u_bar[i]) * R[i, j] * (U[k, j] - u_bar[j])
    dist2 = 0.0
    nom2 = 0.0
    for i in range(nx):
        for j in range(nx):
            dist2 += (X[N, i] - x_bar[i]) * Pt[i, j] * (X[N, j] - x_bar[j])
            nom2 += (X_nom[N, i] - x_bar[i]) * Pt[i, j] * (X_nom[N, j] - x_bar[j])
    cost += nom2
    out[0] = gap
    out[1] = cost
    out[2] = np.sqrt(max(dist2, 0.0))
    out[3] = np.sqrt(max(nom2, 0.0))
    out[4] = step
    out[5] = z[z.shape[0] - 1]


@njit(cache=True)
def write_cut_rows(A_data: Any, pos_cut: Any, lo: Any, hi: Any, rows_term: Any, G: Any,
                   n_active: int, x_bar: Any, alpha: float) -> None:
    """Terminal rows ``G_r x_N - s <= alpha + G_r x_bar`` for ``r < n_active``; the others free.

    Parameters
    ----------
    A_data
        ``A.data`` of the QP, written at ``pos_cut`` (shape (n_term, nx)).
    lo, hi
        Row bounds, written at ``rows_term`` (shape (n_term,)).
    G
        Cut normals, shape (>= n_active, nx).
    """
    n_term, nx = pos_cut.shape
    for r in range(n_term):
        lo[rows_term[r]] = -np.inf
        if r < n_active:
            offset = alpha
            for j in range(nx):
                A_data[pos_cut[r, j]] = G[r, j]
                offset += G[r, j] * x_bar[j]
            hi[rows_term[r]] = offset
        else:
            for j in range(nx):
                A_data[pos_cut[r, j]] = 0.0
            hi[rows_term[r]] = np.inf


@njit(cache=True)
def tangent_cut_into(d: Any, P: Any, out: Any) -> bool:
    """``out = P d / ||d||_P`` (:func:`terminal_sets.tangent_cut`); false, untouched, if d = 0."""
    nx = d.shape[0]
    Pd = np.empty(nx)
    norm2 = 0.0
    for i in range(nx):
        acc = 0.0
        for j in range(nx):
            acc += P[i, j] * d[j]
        Pd[i] = acc
        norm2 += d[i] * acc
    if norm2 <= 1e-24:
        return False
    scale = 1.0 / np.sqrt(norm2)
    for i in range(nx):
        out[i] = Pd[i] * scale
    return True


@njit(cache=True)
def add_cut_and_write(A_data: Any, pos_cut: Any, lo: Any, hi: Any, rows_term: Any, G: Any,
                      count: int, x_N: Any, x_bar: Any, P: Any, alpha: float) -> bool:
    """The tangent cut at ``x_N - x_bar`` into slot ``count % n_term``, then every cut row.

    ``count`` is the number of cuts added so far (the slots fill in order, then the oldest is
    overwritten). Returns whether a cut was added (not when ``x_N = x_bar``).
    """
    n_term, nx = pos_cut.shape
    d = np.empty(nx)
    for i in range(nx):
        d[i] = x_N[i] - x_bar[i]
    added = tangent_cut_into(d, P, G[count % n_term])
    total = count + 1 if added else count
    write_cut_rows(A_data, pos_cut, lo, hi, rows_term, G, min(total, n_term), x_bar, alpha)
    return added


@njit(cache=True)
def _write_and_cut(x0: Any, U_ref: Any, X_ref: Any, Ad: Any, Bd: Any, F: Any, A_data: Any,
                   pos_Ad: Any, ai: Any, aj: Any, pos_Bd: Any, bi: Any, bj: Any, q: Any, lo: Any,
                   hi: Any, z: Any, rows_init: Any, rows_dyn: Any, rows_ubox: Any, x_cols: Any,
                   u_cols: Any, s_col: int, Q: Any, R: Any, Pt: Any, dt: float, x_bar: Any,
                   u_bar: Any, proximal: float, slack_linear: float, u_lower: Any, u_upper: Any,
                   trust: Any, pos_cut: Any, rows_term: Any, G: Any, count: int,
                   alpha: float) -> bool:
    """:func:`_write`, then the cut at the reference's terminal state (``add_cut_and_write``)."""
    _write(x0, U_ref, X_ref, Ad, Bd, F, A_data, pos_Ad, ai, aj, pos_Bd, bi, bj, q, lo, hi, z,
           rows_init, rows_dyn, rows_ubox, x_cols, u_cols, s_col, Q, R, Pt, dt, x_bar, u_bar,
           proximal, slack_linear, u_lower, u_upper, trust)
    return add_cut_and_write(A_data, pos_cut, lo, hi, rows_term, G, count,
                             X_ref[X_ref.shape[0] - 1], x_bar, Pt, alpha)


@njit(cache=True)
def all_finite(x: Any) -> bool:
    """Whether every entry of the 1-D array ``x`` is finite (``np.all(np.isfinite(x))``)."""
    for i in range(x.shape[0]):  # noqa: SIM110 - an explicit loop compiles to a tight scan
        if not np.isfinite(x[i]):
            return False
    return True


@njit(cache=True)
def clip_bounds_into(lo: Any, hi: Any, big: float, lo_out: Any, hi_out: Any) -> None:
    """``lo_out = max(lo, -big)``, ``hi_out = min(hi, big)`` (a solver's finite infinity)."""
    for i in range(lo.shape[0]):
        # written so that a NaN bound stays NaN (as with np.maximum), never a free row
        lo_out[i] = -big if lo[i] < -big else lo[i]
        hi_out[i] = big if hi[i] > big else hi[i]


@njit(cache=True)
def shift_inputs_into(prev: Any, x_N: Any, x_bar: Any, u_bar: Any, K: Any, u_lower: Any,
                      u_upper: Any, out: Any) -> None:
    """The shifted plan of the feasibility proof, clipped to U, into ``out`` (N, nu).

    ``out[k] = prev[k + 1]`` for ``k < N - 1`` and ``out[N - 1] = u_bar + K (x_N - x_bar)``,
    each entry clipped to ``[u_lower, u_upper]`` (``np.clip``).
    """
    N, nu = out.shape
    nx = x_N.shape[0]
    for k in range(N - 1):
        for j in range(nu):
            out[k, j] = min(max(prev[k + 1, j], u_lower[j]), u_upper[j])
    for j in range(nu):
        v = u_bar[j]
        for i in range(nx):
            v += K[j, i] * (x_N[i] - x_bar[i])
        out[N - 1, j] = min(max(v, u_lower[j]), u_upper[j])


@njit(cache=True)
def terminal_check(z: Any, last_cols: Any, x_bar: Any, P: Any, d: Any) -> tuple[float, float]:
    """``d = x_N - x_bar`` (written), and ``(d^T P d, slack)`` of the QP solution ``z``.

    ``last_cols`` are the columns of ``x_N`` in ``z``; the slack is the last entry of ``z``.
    """
    nx = d.shape[0]
    for i in range(nx):
        d[i] = z[last_cols[i]] - x_bar[i]
    acc = 0.0
    for i in range(nx):
        row = 0.0
        for j in range(nx):
            row += P[i, j] * d[j]
        acc += d[i] * row
    return acc, z[z.shape[0] - 1]


#: The read kernel of one vehicle class, written into a generated module per class
#: (:func:`ltv_mpc.models.kernels.kernel_module`) so that numba caches it on disk; ``rhs`` is
#: the vehicle's right-hand side.
READ_KERNEL_SOURCE = """
from numba import njit

from ltv_mpc.discretize import _rollout
from ltv_mpc.qp.fused import _summary, _unpack


@njit(cache=True)
def read_kernel(z, x_cols, u_cols, U_ref, u_lower, u_upper, u_range, x0, p, h, C, Q, R, Pt,
                dt, x_bar, u_bar, X, U, X_nom, Y, Y_nom, out):
    step = _unpack(z, x_cols, u_cols, U_ref, u_lower, u_upper, u_range, X, U)
    _rollout(rhs, x0, U, p, h, X_nom)
    _summary(z, C, Q, R, Pt, dt, x_bar, u_bar, X, U, X_nom, Y, Y_nom, step, out)
"""


def _fused(cls: type[Model]) -> tuple[Callable[..., None], Callable[..., None]]:
    """Per-model compiled kernels ``(reference, read)``, compiled once per machine."""
    read = kernel_module(cls, "fused", READ_KERNEL_SOURCE,
                         (sys.modules[__name__], sys.modules[discretize.__name__]))
    return discretize.kernels(cls).rollout_linearize, read.read_kernel


@dataclass(frozen=True, kw_only=True)
class PlanNumbers:
    """What :meth:`StepWriter.read_plan` computes besides the arrays.

    Attributes
    ----------
    gap
        Prediction gap ``max_k ||C (x_k - x_hat_k)||``, in metres.
    cost
        The paper's cost (eq. 5) of the nominal rollout.
    distance, nominal_distance
        ``||x_N - x_bar||_P`` of the plan and of its nonlinear rollout.
    step
        ``max |u - u_ref|`` relative to each input's range (the SQP step size).
    slack
        Value of the slack variable in the solution (may be a hair negative).
    """

    gap: float
    cost: float
    distance: float
    nominal_distance: float
    step: float
    slack: float


class StepWriter:
    """The two compiled calls of one MPC, with the layout's index maps bound once.

    Parameters
    ----------
    model
        The vehicle model.
    layout
        The QP's fixed pattern.
    dt
        Sampling period, in seconds.
    Q, R, P_terminal
        Stage and terminal weights, shapes (nx, nx), (nu, nu), (nx, nx).
    """

    def __init__(self, model: Model, layout: QPLayout, dt: float, Q: FloatArray,
                 R: FloatArray, P_terminal: FloatArray) -> None:
        N, nx, nu = layout.N, layout.nx, layout.nu
        self._reference, self._read = _fused(type(model))
        self.layout = layout
        self.dt = float(dt)
        self.p = model.parameter_vector()
        self.C = np.ascontiguousarray(model.C, dtype=float)
        self.Q = np.ascontiguousarray(Q, dtype=float)
        self.R = np.ascontiguousarray(R, dtype=float)
        self.Pt = np.ascontiguousarray(P_terminal, dtype=float)
        self.u_lower = np.ascontiguousarray(model.u_lower, dtype=float)
        self.u_upper = np.ascontiguousarray(model.u_upper, dtype=float)
        self.u_range = self.u_upper - self.u_lower
        ai, aj = layout.A_pattern
        bi, bj = layout.B_pattern
        self._ints = tuple(np.ascontiguousarray(a, dtype=np.int64) for a in (
            layout.pos_Ad.reshape(N, -1), ai, aj, layout.pos_Bd.reshape(N, -1), bi, bj))
        self._rows = tuple(np.ascontiguousarray(a, dtype=np.int64) for a in (
            layout.rows_init, layout.rows_dyn, layout.rows_ubox, layout.x_cols,
            layout.u_cols))
        self.X_ref = np.empty((N + 1, nx))
        self.Ad = np.empty((N, nx, nx))
        self.Bd = np.empty((N, nx, nu))
        self.F = np.empty((N, nx))
        self.z = np.empty(layout.n)
        self._out = np.empty(6)

    def linearize(self, x0: FloatArray, U_ref: FloatArray) -> None:
        """Roll ``U_ref`` out from ``x0`` into :attr:`X_ref`; RK4 sensitivities along it.

        Writes :attr:`X_ref`, :attr:`Ad`, :attr:`Bd` and :attr:`F` (``x+ = A x + B u + c``
        with ``c = F - A X_ref - B U_ref``).
        """
        self._reference(x0, U_ref, self.p, self.dt, self.X_ref, self.Ad, self.Bd, self.F)

    def assemble(self, q: FloatArray, lo: FloatArray, hi: FloatArray, x0: FloatArray,
                 U_ref: FloatArray, x_bar: FloatArray, u_bar: FloatArray, proximal: float,
                 slack_linear: float, trust: FloatArray,
                 cuts: tuple[FloatArray, int, float] | None = None) -> bool:
        """Write the values of the last :meth:`linearize` into the QP, in place.

        Writes ``layout.A.data`` (dynamics blocks), ``q``, ``lo``, ``hi`` (initial state,
        dynamics, input rows: the box intersected with ``|u - U_ref| <= trust``) and :attr:`z`
        (the primal warm start: the reference, slack 0). With ``cuts = (G, count, alpha)`` it
        also adds the tangent cut at the reference's terminal state to the remembered normals
        ``G`` and writes the cut rows (:func:`add_cut_and_write`); returns whether it added one.
        """
        lay = self.layout
        args = (x0, U_ref, self.X_ref, self.Ad, self.Bd, self.F, lay.A.data, *self._ints, q, lo,
                hi, self.z, *self._rows, lay.s_col, self.Q, self.R, self.Pt, self.dt, x_bar,
                u_bar, float(proximal), float(slack_linear), self.u_lower, self.u_upper, trust)
        if cuts is None:
            write: Any = _write
            write(*args)
            return False
        G, count, alpha = cuts
        write_and_cut: Any = _write_and_cut
        return bool(write_and_cut(*args, lay.pos_cut, lay.rows_term, G, int(count),
                                  float(alpha)))

    def read_plan(self, z: FloatArray, U_ref: FloatArray, x0: FloatArray, x_bar: FloatArray,
                  u_bar: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray,
                                              FloatArray, PlanNumbers]:
        """Unpack a QP solution: ``(X, U, X_nom, Y, Y_nom, numbers)``, new arrays each call.

        ``U`` is the planned inputs projected on U (solver tolerances may leave an input a hair
        outside), ``X_nom`` their nonlinear rollout from ``x0``, ``Y`` and ``Y_nom`` the outputs.
        """
        lay = self.layout
        N, nx, nu = lay.N, lay.nx, lay.nu
        X = np.empty((N + 1, nx))
        U = np.empty((N, nu))
        X_nom = np.empty((N + 1, nx))
        Y = np.empty((N + 1, self.C.shape[0]))
        Y_nom = np.empty((N + 1, self.C.shape[0]))
        out = self._out
        self._read(z, self._rows[3], self._rows[4], U_ref, self.u_lower, self.u_upper,
                   self.u_range, x0, self.p, self.dt, self.C, self.Q, self.R, self.Pt,
                   self.dt, x_bar, u_bar, X, U, X_nom, Y, Y_nom, out)
        numbers = PlanNumbers(gap=float(out[0]), cost=float(out[1]), distance=float(out[2]),
                              nominal_distance=float(out[3]), step=float(out[4]),
                              slack=float(out[5]))
        return X, U, X_nom, Y, Y_nom, numbers


source_digest(sys.modules[__name__])  # the kernels' cache key reads this source now (kernels.py)
