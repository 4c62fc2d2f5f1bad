"""Values of the QP, written in place into the fixed pattern of :class:`QPLayout`.

Nothing here builds a sparse matrix: every method writes numbers into ``P.data``, ``q``,
``A.data``, ``l`` and ``u`` through the layout's precomputed index maps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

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
    P_changed, A_changed
        Set by the writers, cleared by the backend after it has read them, so that a backend
        refactors only when the matrices really changed.
    """

    layout: QPLayout
    q: FloatArray
    l: FloatArray
    u: FloatArray
    terminal_cone: TerminalCone | None = None
    P_changed: bool = True
    A_changed: bool = True

    @classmethod
    def empty(cls, layout: QPLayout) -> QPProblem:
        """Zero cost and free rows; constant rows (the boxes) are set by the caller."""
        m = layout.m
        return cls(layout=layout, q=np.zeros(layout.n), l=np.full(m, -np.inf),
                   u=np.full(m, np.inf))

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
        self.P_changed = True

    def set_state_boxes(self, x_lower: FloatArray, x_upper: FloatArray) -> None:
        """Bounds of the bounded state components, the same at every stage 1..N."""
        lay = self.layout
        self.l[lay.rows_xbox] = x_lower[lay.xbox_index][None, :]
        self.u[lay.rows_xbox] = x_upper[lay.xbox_index][None, :]

    def set_norm_polygons(self) -> None:
        """Two-sided bounds of the polygon rows of the norm constraints (QP variant)."""
        lay = self.layout
        start = 0
        for poly in lay.norm_polygons:
            cols = slice(start, start + len(poly.normals))
            self.l[lay.rows_norm[:, cols]] = -poly.offset
            self.u[lay.rows_norm[:, cols]] = poly.offset
            start += len(poly.normals)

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
