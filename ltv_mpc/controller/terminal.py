"""The terminal constraint ``||x_N - x_bar||_P <= alpha + s`` as one small interface.

One implementation per way of writing it into the QP:

============================  ===========================================================
:class:`NoTerminal`           ``terminal="none"``: no terminal rows, the slack fixed at 0
:class:`InnerPolytope`        ``terminal="polytope"``: the inner polytope ``H d <= alpha h``
:class:`ExactCone`            ``terminal="ellipsoid"`` on a conic backend: one second-order cone
:class:`CuttingPlanes`        ``terminal="ellipsoid"`` on a QP backend: tangent cuts, added and
                              re-solved while the plan leaves the ellipsoid
============================  ===========================================================

The controller calls, in this order: :meth:`Terminal.bind` once its layout and problem exist;
:meth:`Terminal.write` at every linearization (the QP's values, terminal rows included);
:meth:`Terminal.solve` for the QP solves of one linearization; :meth:`Terminal.satisfied` and
:meth:`Terminal.active_cuts` for the report; :meth:`Terminal.forget` whenever the controller's
memory is reset.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import ClassVar, NamedTuple

import numpy as np

from ltv_mpc.controller.options import MPCOptions
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem, TerminalCone
from ltv_mpc.qp.fused import StepWriter, tangent_cut_into, terminal_check, write_cut_rows
from ltv_mpc.qp.layout import QPLayout
from ltv_mpc.solvers.base import Backend, SolveResult
from terminal_sets import inner_polytope


class StepData(NamedTuple):
    """What one assembly of the QP needs besides the linearization in the writer.

    ``x0`` (nx,) the measured state, ``U_ref`` (N, nu) the reference inputs, ``x_bar`` (nx,)
    and ``u_bar`` (nu,) the steady state of theta, ``proximal`` the weight of
    ``||u - u_ref||^2``, ``slack_weight`` the slack's linear cost and ``trust`` (nu,) the
    half-widths of the input trust region.
    """

    x0: FloatArray
    U_ref: FloatArray
    x_bar: FloatArray
    u_bar: FloatArray
    proximal: float
    slack_weight: float
    trust: FloatArray


class Solves(NamedTuple):
    """The QP solves of one linearization.

    ``result`` of the last solve; ``iterations`` summed over the solves (a backend's ``-1``
    counted as 0); ``solves`` in all; ``resolves`` the extra ones for cuts; ``solver_ms`` the
    solver's own time summed, in milliseconds.
    """

    result: SolveResult
    iterations: int
    solves: int
    resolves: int
    solver_ms: float


class Terminal(ABC):
    """How one terminal mode is written into the QP and checked.

    Parameters
    ----------
    P
        Terminal weight, shape (nx, nx), symmetric positive definite.
    options
        The controller's options.
    """

    #: ``MPC(terminal=...)`` of this implementation.
    mode: ClassVar[str]
    #: The layout's ``terminal_rows``.
    rows: ClassVar[str]
    #: Whether a cold start far from the set should be delegated to a conic backend.
    conic_cold_start: ClassVar[bool] = False

    def __init__(self, P: FloatArray, options: MPCOptions) -> None:
        self.P = P
        self.options = options
        self.layout: QPLayout | None = None
        self.problem: QPProblem | None = None

    @property
    def n_rows(self) -> int:
        """Terminal rows preallocated in the layout."""
        return self.options.n_cuts

    @property
    def has_slack(self) -> bool:
        """Whether the exact-penalty slack may be positive (``soft_terminal`` with rows)."""
        return self.options.soft_terminal

    def bind(self, layout: QPLayout, problem: QPProblem) -> None:
        """Attach the QP this instance writes into (once, before any other call)."""
        self.layout = layout
        self.problem = problem

    def write(self, writer: StepWriter, step: StepData, alpha: float) -> None:
        """Write the QP of the writer's last linearization, terminal rows included."""
        problem = self._problem()
        problem.A_changed = True
        writer.assemble(problem.q, problem.l, problem.u, step.x0, step.U_ref, step.x_bar,
                        step.u_bar, step.proximal, step.slack_weight, step.trust)
        self.write_rows(step.x_bar, alpha)
        self.shift_slack(writer, step.x_bar, alpha)

    def reference_slack(self, d: FloatArray, alpha: float) -> float:
        """A slack with which a terminal state at ``d = x_N - x_bar`` meets the terminal rows.

        For the ellipsoid it is ``max(||d||_P - alpha, 0)``: the least that meets its cone,
        and, as every tangent cut has ``g^T d <= ||d||_P``, one that meets every cut, those a
        re-solve adds included (the least for the cuts of the moment could be smaller).

        Parameters
        ----------
        d
            The terminal state's offset from the set's centre, shape (nx,).
        alpha
            The set's radius (P-norm).

        Returns
        -------
        float
            The slack, >= 0; 0 when the constraint has no slack.
        """
        if not self.has_slack:
            return 0.0
        return max(float(np.sqrt(max(float(d @ self.P @ d), 0.0))) - alpha, 0.0)

    def shift_slack(self, writer: StepWriter, x_bar: FloatArray, alpha: float) -> None:
        """With the QP in deviations, measure the slack from the reference's own.

        The origin (:attr:`QPProblem.origin`, the writer's reference ``z``) then meets the
        terminal rows, and no row value grows with the distance to the set: far from it the
        slack is of the order of that distance, and a solver's relative tolerance with it.

        Parameters
        ----------
        writer
            The step's writer; its ``z`` (the origin when ``problem.shifted``) gets the slack.
        x_bar
            The terminal set's centre, shape (nx,).
        alpha
            The set's radius (P-norm).
        """
        problem, layout = self._problem(), self._layout()
        if problem.shifted:
            d = writer.z[layout.x_cols[-1]] - x_bar
            writer.z[layout.s_col] = self.reference_slack(d, alpha)

    def write_rows(self, x_bar: FloatArray, alpha: float) -> None:
        """Move the terminal rows to the centre ``x_bar`` and radius ``alpha`` (P-norm)."""
        return None

    def set_up(self, x_bar: FloatArray, alpha: float) -> None:
        """Write the terminal rows' constant part, before the backend's set-up."""
        return None

    def after_setup(self, x_bar: FloatArray, alpha: float) -> None:
        """Anything to write once the backend is set up (the cut rows)."""
        return None

    def solve(self, backend: Backend, x_bar: FloatArray, alpha: float,
              max_resolves: int) -> Solves:
        """Solve the QP as written (one solve; :class:`CuttingPlanes` re-solves)."""
        result = backend.solve()
        return Solves(result=result, iterations=max(result.iterations, 0), solves=1,
                      resolves=0, solver_ms=result.solver_ms)

    @abstractmethod
    def satisfied(self, distance: float, alpha: float) -> bool:
        """Whether a plan at P-distance ``distance`` meets the hard constraint of radius alpha."""

    def active_cuts(self) -> int:
        """Cutting planes in the QP (0 but for :class:`CuttingPlanes`)."""
        return 0

    def fresh_duals(self, y: FloatArray | None) -> FloatArray | None:
        """Duals for a warm start (:class:`CuttingPlanes` zeroes the rows of new cuts)."""
        return y

    def forget(self) -> None:
        """Forget what was learnt between solves (the cuts)."""
        return None

    def _problem(self) -> QPProblem:
        if self.problem is None:
            raise RuntimeError("Terminal.bind() must be called first")
        return self.problem

    def _layout(self) -> QPLayout:
        if self.layout is None:
            raise RuntimeError("Terminal.bind() must be called first")
        return self.layout


class NoTerminal(Terminal):
    """No terminal constraint: no rows, and the slack fixed at zero."""

    mode = "none"
    rows = "none"

    @property
    def has_slack(self) -> bool:
        """Never: there is no constraint to soften."""
        return False

    def satisfied(self, distance: float, alpha: float) -> bool:
        """Always: there is no constraint."""
        return True


class _Exact(Terminal):
    """A terminal set written exactly (cone) or inside it (polytope): a tight check."""

    def satisfied(self, distance: float, alpha: float) -> bool:
        """Within the solver's tolerance of the radius."""
        return distance <= alpha * (1.0 + 1e-3) + 1e-6


class InnerPolytope(_Exact):
    """The inner polytope ``H (x_N - x_bar) <= alpha h + s`` of the ellipsoid (Lemma 2)."""

    mode = "polytope"
    rows = "polytope"

    def __init__(self, P: FloatArray, options: MPCOptions) -> None:
        super().__init__(P, options)
        self.polytope = inner_polytope(P, options.terminal_facets)

    @property
    def n_rows(self) -> int:
        """One row per facet."""
        return int(self.polytope.H.shape[0])

    def write_rows(self, x_bar: FloatArray, alpha: float) -> None:
        """Upper bounds ``alpha h + H x_bar`` of the rows ``H x_N - s``."""
        problem, layout = self._problem(), self._layout()
        problem.u[layout.rows_term] = self.polytope.h * alpha + self.polytope.H @ x_bar

    def reference_slack(self, d: FloatArray, alpha: float) -> float:
        """``max(max_i (H d - alpha h)_i, 0)``: the least slack meeting every facet row (0
        without a slack); the parameters as in :meth:`Terminal.reference_slack`."""
        if not self.has_slack:
            return 0.0
        return max(float(np.max(self.polytope.H @ d - alpha * self.polytope.h)), 0.0)

    def set_up(self, x_bar: FloatArray, alpha: float) -> None:
        """The rows' coefficients ``H`` and their bounds."""
        self._problem().set_terminal_rows(self.polytope.H,
                                          self.polytope.h * alpha + self.polytope.H @ x_bar)


class ExactCone(_Exact):
    """The ellipsoid as one second-order cone ``||L^T (x_N - x_bar)|| <= alpha + s``."""

    mode = "ellipsoid"
    rows = "cone"

    def write_rows(self, x_bar: FloatArray, alpha: float) -> None:
        """The cone's centre and radius."""
        cone = self._problem().terminal_cone
        if cone is not None:
            cone.x_bar = x_bar
            cone.alpha = alpha

    def shift_slack(self, writer: StepWriter, x_bar: FloatArray, alpha: float) -> None:
        """The slack stays measured from 0: the cone is for interior-point backends, whose
        tolerances are relative to the data's norms, not to the row values, and an origin on
        the cone's boundary can make them fail (docs/tuning.md, "Hard bounds")."""

    def set_up(self, x_bar: FloatArray, alpha: float) -> None:
        """The cone, with ``L`` the Cholesky factor of ``P``."""
        L = np.asarray(np.linalg.cholesky(self.P), dtype=np.float64)
        self._problem().terminal_cone = TerminalCone(L=L, x_bar=x_bar, alpha=alpha)


class CuttingPlanes(Terminal):
    """The ellipsoid by tangent cuts ``g^T (x_N - x_bar) <= alpha + s`` on a QP backend.

    The cuts are remembered between steps (each is valid for any centre and radius); the
    reference's terminal state adds one at each linearization, and each solve whose plan leaves
    the ellipsoid by more than ``cut_tolerance`` adds one and re-solves, warm-started. A cut
    keeps its row (and so its dual) until the oldest is overwritten.
    """

    mode = "ellipsoid"
    rows = "cuts"
    conic_cold_start = True

    def __init__(self, P: FloatArray, options: MPCOptions) -> None:
        super().__init__(P, options)
        self._P_c = np.ascontiguousarray(P, dtype=float)
        self.normals = np.zeros((options.n_cuts, P.shape[0]))
        self.count = 0
        self.fresh_slots: list[int] = []
        self._d = np.empty(P.shape[0])
        self._x_N_cols = np.zeros(0, dtype=np.int64)

    def bind(self, layout: QPLayout, problem: QPProblem) -> None:
        """Attach the QP and bind the terminal state's columns."""
        super().bind(layout, problem)
        self._x_N_cols = np.ascontiguousarray(layout.x_cols[-1], dtype=np.int64)

    def write(self, writer: StepWriter, step: StepData, alpha: float) -> None:
        """Assemble, adding the cut at the reference's terminal state, in one compiled call."""
        problem = self._problem()
        ellipsoid = problem.terminal_ellipsoid
        if ellipsoid is not None:
            ellipsoid.x_bar[:] = step.x_bar
            ellipsoid.alpha = float(alpha)
        problem.A_changed = True
        slot = self.count % self.options.n_cuts
        if writer.assemble(problem.q, problem.l, problem.u, step.x0, step.U_ref, step.x_bar,
                           step.u_bar, step.proximal, step.slack_weight, step.trust,
                           cuts=(self.normals, self.count, alpha)):
            self.count += 1
            self.fresh_slots.append(slot)
        self.shift_slack(writer, step.x_bar, alpha)

    def set_up(self, x_bar: FloatArray, alpha: float) -> None:
        """The ellipsoid the cuts approximate, for backends that take it exactly
        (:attr:`QPProblem.terminal_ellipsoid`)."""
        L = np.asarray(np.linalg.cholesky(self.P), dtype=np.float64)
        self._problem().terminal_ellipsoid = TerminalCone(L=L, x_bar=np.array(x_bar, dtype=float),
                                                          alpha=float(alpha))

    def after_setup(self, x_bar: FloatArray, alpha: float) -> None:
        """Write the remembered cuts' rows."""
        self._write_cuts(x_bar, alpha)

    def solve(self, backend: Backend, x_bar: FloatArray, alpha: float,
              max_resolves: int) -> Solves:
        """Solve; add a tangent cut and re-solve while the plan leaves the ellipsoid."""
        result = backend.solve()
        iterations, solver_ms, resolves = max(result.iterations, 0), result.solver_ms, 0
        tol = self.options.cut_tolerance
        while result.status.usable and resolves < max_resolves:
            assert result.x is not None
            dist2, slack = terminal_check(result.x, self._x_N_cols, x_bar, self._P_c, self._d)
            # the constraint is ||d||_P <= alpha + s: accept a relative miss of its radius
            if dist2 <= ((alpha + max(slack, 0.0)) * (1.0 + tol)) ** 2 or not self._add_cut():
                break
            self._write_cuts(x_bar, alpha)
            backend.update(self._problem())
            backend.warm_start(result.x, self.fresh_duals(result.y))
            result = backend.solve()
            iterations += max(result.iterations, 0)
            solver_ms += result.solver_ms
            resolves += 1
        return Solves(result=result, iterations=iterations, solves=1 + resolves,
                      resolves=resolves, solver_ms=solver_ms)

    def satisfied(self, distance: float, alpha: float) -> bool:
        """Within ``cut_tolerance`` of the radius (what the cut loop accepts)."""
        return distance <= alpha * (1.0 + self.options.cut_tolerance)

    def active_cuts(self) -> int:
        """Remembered cuts, at most the preallocated rows."""
        return min(self.count, self.options.n_cuts)

    def fresh_duals(self, y: FloatArray | None) -> FloatArray | None:
        """A copy of ``y`` with the rows of the cuts added since the last call zeroed."""
        fresh = self.fresh_slots
        if y is not None and fresh:
            y = y.copy()
            y[self._layout().rows_term[fresh]] = 0.0
        fresh.clear()
        return y

    def forget(self) -> None:
        """Drop every cut."""
        self.normals[:] = 0.0
        self.count = 0
        self.fresh_slots.clear()

    def _add_cut(self) -> bool:
        """Remember the tangent cut in the direction of the last check (false for ``d = 0``)."""
        slot = self.count % self.options.n_cuts
        if not tangent_cut_into(np.ascontiguousarray(self._d), self.P, self.normals[slot]):
            return False
        self.count += 1
        self.fresh_slots.append(slot)
        return True

    def _write_cuts(self, x_bar: FloatArray, alpha: float) -> None:
        """Rows ``g^T x_N - s <= alpha + g^T x_bar`` of the remembered cuts; the rest free."""
        problem, layout = self._problem(), self._layout()
        write_cut_rows(layout.A.data, layout.pos_cut, problem.l, problem.u, layout.rows_term,
                       self.normals, self.active_cuts(), x_bar, float(alpha))
        problem.A_changed = True


def make_terminal(mode: str, *, conic: bool, P: FloatArray, options: MPCOptions) -> Terminal:
    """The implementation of ``mode`` for a conic (exact cones) or a pure QP backend."""
    if mode == "none":
        return NoTerminal(P, options)
    if mode == "polytope":
        return InnerPolytope(P, options)
    return ExactCone(P, options) if conic else CuttingPlanes(P, options)
