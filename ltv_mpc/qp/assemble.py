"""Values of the QP, written in place into the fixed pattern of :class:`QPLayout`.

Nothing here builds a sparse matrix: every method writes numbers into ``P.data``, ``q``,
``A.data``, ``l`` and ``u`` through the layout's precomputed index maps.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit

from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.layout import QPLayout


@dataclass(kw_only=True)
class TerminalCone:
    """Data of the terminal second-order cone ``||L^T (x_N - x_bar)|| <= alpha + s``.

    ``L`` is a factor of the terminal weight, ``P = L L^T``; conic backends read it.
    """

    L: FloatArray
    x_bar: FloatArray
    alpha: float


@dataclass(kw_only=True)
class QPProblem:
    """The mutable numbers of one agent's QP (the pattern lives in :attr:`layout`).

    Attributes
    ----------
    origin
        The point, shape (n,), that the backends measure the variables from: they solve for
        ``dz = z - origin`` (:func:`deviation_into`) and return ``z``. The controller sets it to
        the step's reference (the shifted plan rolled out from the measured state), so that the
        numbers a solver sees, and with them its relative tolerances, do not grow with the
        distance from the origin of the state space. Zeros by default (absolute coordinates).
    shifted
        Whether :attr:`origin` may be non-zero (set with it): backends skip the shift if not.
    terminal_ellipsoid
        The ellipsoid that the terminal rows approximate by tangent cuts (the pure QP variant
        with cutting planes), for a backend that can also take it exactly: the interior point
        of ``osqp_ipm`` solves with it in place of the cut rows. ``None`` otherwise; pure QP
        backends ignore it.
    P_changed, A_changed
        Set by the writers, cleared by the backend after it has read them, so that a backend
        refactors only when the matrices really changed.
    """

    layout: QPLayout
    q: FloatArray
    l: FloatArray
    u: FloatArray
    terminal_cone: TerminalCone | None = None
    terminal_ellipsoid: TerminalCone | None = None
    origin: FloatArray = field(default_factory=lambda: np.zeros(0))
    shifted: bool = False
    P_changed: bool = True
    A_changed: bool = True

    @classmethod
    def empty(cls, layout: QPLayout) -> QPProblem:
        """Zero cost and free rows; constant rows (the boxes) are set by the caller."""
        m = layout.m
        return cls(layout=layout, q=np.zeros(layout.n), l=np.full(m, -np.inf),
                   u=np.full(m, np.inf), origin=np.zeros(layout.n))

    def deviation_vectors(self, big: float, q_out: FloatArray, l_out: FloatArray,
                          u_out: FloatArray, scratch: FloatArray) -> None:
        """``q``, ``l``, ``u`` of the QP in ``dz = z - origin``, bounds clipped to ``+-big``.

        ``q_out = q + P origin`` (the cost's gradient at the origin, its constant dropped) and
        ``l_out, u_out = l - A origin, u - A origin``; ``scratch`` has shape (m,). The matrices
        are unchanged. One compiled pass (:func:`deviation_into`).
        """
        P, A = self.layout.P, self.layout.A
        deviation_into(P.indptr, P.indices, P.data, A.indptr, A.indices, A.data, self.origin,
                       self.q, self.l, self.u, float(big), q_out, l_out, u_out, scratch)

    @property
    def P(self) -> object:
        """Upper-triangular CSC cost matrix (shared with the layout)."""
        return self.layout.P

    @property
    def A(self) -> object:
        """CSC constraint matrix (shared with the layout)."""
        return self.layout.A

    # -- rarely changing values --------------------------------------------------------------
    def set_weights(self, *, Q: FloatArray, R: FloatArray, P_terminal: FloatArray, dt: float,
                    proximal: float, slack_quadratic: float) -> None:
        """Write the Hessian: ``2 dt Q`` per stage, ``2 P`` at the end, ``2 (dt R + prox I)``."""
        lay = self.layout
        data = lay.P.data
        qi, qj = lay.Q_pattern
        ri, rj = lay.R_pattern
        data[lay.pos_Q] = 2.0 * dt * Q[qi, qj][None, :]
        Rw = 2.0 * dt * R[ri, rj] + 2.0 * proximal * (ri == rj)
        data[lay.pos_R] = Rw[None, :]
        fi, fj = np.triu_indices(lay.nx)
        data[lay.pos_Pf] = 2.0 * P_terminal[fi, fj]
        data[lay.pos_s] = 2.0 * slack_quadratic
        data[lay.pos_soft] = 2.0 * slack_quadratic
        self.P_changed = True

    def set_state_boxes(self, x_lower: FloatArray, x_upper: FloatArray) -> None:
        """Bounds of the bounded state components, the same at every stage 1..N."""
        lay = self.layout
        self.l[lay.rows_xbox] = x_lower[lay.xbox_index][None, :]
        self.u[lay.rows_xbox] = x_upper[lay.xbox_index][None, :]

    def set_norm_polygons(self, margin: Callable[[float], float] | None = None) -> None:
        """Two-sided bounds of the polygon rows of the norm constraints (QP variant), each
        offset shrunk by ``margin(offset)`` (in the norm's unit) if given."""
        lay = self.layout
        start = 0
        for poly in lay.norm_polygons:
            cols = slice(start, start + len(poly.normals))
            offset = poly.offset - (0.0 if margin is None else margin(poly.offset))
            self.l[lay.rows_norm[:, cols]] = -offset
            self.u[lay.rows_norm[:, cols]] = offset
            start += len(poly.normals)

    def set_state_slacks(self, weight: float) -> None:
        """The soft QP's state-bound slacks: ``slack >= 0`` at linear cost ``weight`` each."""
        lay = self.layout
        self.l[lay.rows_soft] = 0.0
        self.u[lay.rows_soft] = np.inf
        self.q[lay.soft_cols] = weight

    def set_slack_bounds(self, upper: float) -> None:
        """``0 <= s <= upper``; ``upper = 0`` makes the terminal constraint hard."""
        self.l[self.layout.row_slack] = 0.0
        self.u[self.layout.row_slack] = upper

    # -- every step (the rest is written by :class:`ltv_mpc.qp.fused.StepWriter`) ------------
    def set_terminal_rows(self, G: FloatArray, offset: FloatArray) -> None:
        """Rows ``G x_N - s <= offset``, shapes (n_term, nx), (n_term,); NaN frees a row."""
        lay = self.layout
        lay.A.data[lay.pos_cut] = G
        free = np.isnan(offset)
        self.u[lay.rows_term] = np.where(free, np.inf, offset)
        self.l[lay.rows_term] = -np.inf
        self.A_changed = True


@njit(cache=True)
def deviation_into(P_indptr: Any, P_indices: Any, P_data: Any, A_indptr: Any, A_indices: Any,
                   A_data: Any, origin: Any, q: Any, lo: Any, hi: Any, big: float, q_out: Any,
                   lo_out: Any, hi_out: Any, scratch: Any) -> None:
    """The vectors of the QP shifted to ``origin`` (see :meth:`QPProblem.deviation_vectors`).

    ``P`` is the upper triangle of a symmetric matrix and ``A`` a CSC matrix, both as
    ``(indptr, indices, data)``. A NaN bound stays NaN and an infinite one infinite (then
    clipped to ``+-big``, a solver's finite infinity).
    """
    n = origin.shape[0]
    m = lo.shape[0]
    shifted = False
    for j in range(n):
        q_out[j] = q[j]
        shifted = shifted or origin[j] != 0.0
    if not shifted:  # absolute coordinates: the bounds clipped, nothing else
        for i in range(m):
            lo_out[i] = -big if lo[i] < -big else lo[i]
            hi_out[i] = big if hi[i] > big else hi[i]
        return
    for j in range(n):
        oj = origin[j]
        for p in range(P_indptr[j], P_indptr[j + 1]):
            i = P_indices[p]
            v = P_data[p]
            q_out[i] += v * oj
            if i != j:
                q_out[j] += v * origin[i]
    for i in range(m):
        scratch[i] = 0.0
    for j in range(n):
        oj = origin[j]
        if oj != 0.0:
            for p in range(A_indptr[j], A_indptr[j + 1]):
                scratch[A_indices[p]] += A_data[p] * oj
    for i in range(m):
        a = lo[i] - scratch[i]
        b = hi[i] - scratch[i]
        # written so that a NaN bound stays NaN (as with np.maximum), never a free row
        lo_out[i] = -big if a < -big else a
        hi_out[i] = big if b > big else b
