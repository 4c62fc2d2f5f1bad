"""Values of the QP, written in place into the fixed pattern of :class:`QPLayout`.

Nothing here builds a sparse matrix: every method writes numbers into ``P.data``, ``q``,
``A.data``, ``l`` and ``u`` through the layout's precomputed index maps.
"""

from __future__ import annotations

from dataclasses import dataclass, field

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
    _tmp_c: FloatArray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def empty(cls, layout: QPLayout) -> QPProblem:
        """Zero cost and free rows; constant rows (the boxes) are set by the caller."""
        m = layout.m
        prob = cls(layout=layout, q=np.zeros(layout.n), l=np.full(m, -np.inf),
                   u=np.full(m, np.inf))
        prob._tmp_c = np.zeros((layout.N, layout.nx))
        return prob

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

    # -- every step ----------------------------------------------------------------------------
    def set_initial_state(self, x0: FloatArray) -> None:
        """``x_0 = x(t_k)``."""
        rows = self.layout.rows_init
        self.l[rows] = x0
        self.u[rows] = x0

    def set_dynamics(self, Ad: FloatArray, Bd: FloatArray, F: FloatArray, X_ref: FloatArray,
                     U_ref: FloatArray) -> None:
        """Affine LTV dynamics ``x_{k+1} = A_k x_k + B_k u_k + c_k`` about the reference."""
        lay = self.layout
        data = lay.A.data
        ai, aj = lay.A_pattern
        bi, bj = lay.B_pattern
        data[lay.pos_Ad] = -Ad[:, ai, aj]
        data[lay.pos_Bd] = -Bd[:, bi, bj]
        c = self._tmp_c
        np.matmul(Ad, X_ref[: lay.N, :, None], out=c[:, :, None])
        c += np.matmul(Bd, U_ref[:, :, None])[:, :, 0]
        np.subtract(F, c, out=c)
        self.l[lay.rows_dyn] = c
        self.u[lay.rows_dyn] = c
        self.A_changed = True

    def set_linear_cost(self, *, Q: FloatArray, R: FloatArray, P_terminal: FloatArray,
                        dt: float, x_bar: FloatArray, u_bar: FloatArray, U_ref: FloatArray,
                        proximal: float, slack_linear: float) -> None:
        """Linear cost of the deviations from ``(x_bar, u_bar)`` and of the proximal term."""
        lay = self.layout
        self.q[lay.x_cols[: lay.N]] = (-2.0 * dt * (Q @ x_bar))[None, :]
        self.q[lay.x_cols[lay.N]] = -2.0 * (P_terminal @ x_bar)
        self.q[lay.u_cols] = (-2.0 * dt * (R @ u_bar))[None, :] - 2.0 * proximal * U_ref
        self.q[lay.s_col] = slack_linear

    def set_input_bounds(self, u_lower: FloatArray, u_upper: FloatArray, U_ref: FloatArray,
                         trust_region: FloatArray) -> None:
        """Input box intersected with the trust region ``|u_k - u_ref,k| <= tr``."""
        rows = self.layout.rows_ubox
        centre = np.clip(U_ref, u_lower, u_upper)
        self.l[rows] = np.maximum(u_lower, centre - trust_region)
        self.u[rows] = np.minimum(u_upper, centre + trust_region)

    def set_terminal_rows(self, G: FloatArray, offset: FloatArray) -> None:
        """Rows ``G x_N - s <= offset``, shapes (n_term, nx), (n_term,); NaN frees a row."""
        lay = self.layout
        lay.A.data[lay.pos_cut] = G
        free = np.isnan(offset)
        self.u[lay.rows_term] = np.where(free, np.inf, offset)
        self.l[lay.rows_term] = -np.inf
        self.A_changed = True
