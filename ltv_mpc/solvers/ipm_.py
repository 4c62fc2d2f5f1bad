"""An interior-point backend on the QP's fixed pattern, and the ADMM-then-interior-point hybrid.

``ipm``
    A Mehrotra predictor-corrector interior point (:mod:`ltv_mpc.solvers.ipm_kernels`), set up
    once per agent: the KKT pattern, its ordering and the symbolic LDL^T are computed at
    :meth:`IpmBackend.setup`; each solve only refactors numerically. It starts warm from the
    controller's warm start (the shifted previous plan and multipliers). Its work hardly
    depends on the active set or the conditioning: a handful of iterations of one
    factorization and two triangular solves each, where ADMM may need hundreds.
``osqp_ipm`` (the default)
    OSQP with an iteration budget (``admm_budget``); a QP that OSQP does not solve within it is
    solved by the interior point, warm from OSQP's iterate. After ``ipm_hold_after`` such
    handovers in a row (``ipm_hold_after_setup`` on a new workspace, before its first hold and
    before OSQP has solved a QP: its first solves, after the cold start, are mostly handovers)
    it goes straight to the interior point for ``ipm_hold`` solves, then
    lets OSQP try again (a probe); after a probe OSQP fails it holds again, twice as long up to
    ``ipm_hold_max``; a QP OSQP solves ends the hold. The easy steps keep OSQP's warm-started
    speed; the hard ones (theta moving, many inputs saturating, a gust) cost one interior-point
    solve. OSQP's workspace is brought up to date only when OSQP runs.

Both are pure QP backends (``conic = False``) that take the ellipsoidal terminal set exactly
when the cutting planes publish it (:attr:`QPProblem.terminal_ellipsoid`), or the inner
polytope (``terminal="polytope"``).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections import OrderedDict
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.sparse as sp

from ltv_mpc.errors import ConfigError, bad_value
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.qp.fused import BoundKernel, clip_bounds_into
from ltv_mpc.solvers import ipm_kernels as kern
from ltv_mpc.solvers.base import BackendInfo, SolveResult, SolveStatus, checked
from ltv_mpc.solvers.osqp_ import DEFAULT_SETTINGS, OSQP_INFTY, OsqpBackend

#: Settings of the interior point: stopping tolerance ``eps`` (dual residual relative to
#: ``1 + ||q||``, primal to ``1 + max(||b_eq||, ||A z||)``, mean complementarity absolute),
#: ``max_iter``, the static regularization ``delta`` of the KKT matrix, and the start: slacks
#: at least ``initial_slack`` and multipliers centred on ``initial_slack * initial_dual`` (cold);
#: or, with ``warm_start`` and a warm start given (the previous solution, shifted), the slacks
#: at the primal start and the multipliers given, each at least ``warm_slack_floor`` and
#: ``warm_dual_floor``, the smaller of each pair raised until their product is at least
#: ``warm_mu``. It stops as primal infeasible when the multipliers have become a certificate
#: of it to ``eps_infeasible`` (OSQP's default ``eps_prim_inf``; the test in
#: :func:`~ltv_mpc.solvers.ipm_kernels.ipm_solve`; 0: never).
IPM_DEFAULTS: dict[str, Any] = {"eps": 1e-6, "max_iter": 80, "delta": 1e-9,
                                "eps_infeasible": 1e-4,
                                "initial_slack": 1.0, "initial_dual": 10.0,
                                "warm_start": True, "warm_slack_floor": 0.03,
                                "warm_dual_floor": 1e-5, "warm_mu": 1.0}

#: The hybrid's own settings: OSQP's iteration budget before the interior point takes over;
#: after ``ipm_hold_after`` handovers in a row (``ipm_hold_after_setup`` on a new workspace,
#: until its first hold or the first QP OSQP solves), the solves that go straight to the
#: interior point (``ipm_hold``; 0: never), doubled after each probe OSQP fails, up to
#: ``ipm_hold_max``.
HYBRID_DEFAULTS: dict[str, Any] = {"admm_budget": 10, "ipm_hold": 3, "ipm_hold_after": 2,
                                   "ipm_hold_after_setup": 1, "ipm_hold_max": 12}

_STATUS = {kern.SOLVED: (SolveStatus.SOLVED, "solved"),
           kern.MAX_ITER: (SolveStatus.MAX_ITERATIONS, "maximum iterations reached"),
           kern.NUMERICAL: (SolveStatus.NUMERICAL_ERROR, "non-finite iterate"),
           kern.BAD_DATA: (SolveStatus.FAILED, "bad data: some l > u or NaN bound"),
           kern.INFEASIBLE: (SolveStatus.PRIMAL_INFEASIBLE, "primal infeasible"),
           # no certificate: the primal residual stopped falling above the tolerance
           kern.STALLED: (SolveStatus.MAX_ITERATIONS, "stalled: primal residual above the "
                          "tolerance, complementarity converged")}


def minimum_degree(N: int, I: np.ndarray, J: np.ndarray) -> np.ndarray:
    """An elimination order of the graph with the edges ``(I[e], J[e])`` (either direction,
    self loops and repeats ignored) by minimum degree (exact degrees; among the nodes of the
    minimum degree and one more, the least fill first, then the lowest index).

    Returns
    -------
    ndarray
        The nodes in elimination order, shape (N,).
    """
    order = np.empty(N, dtype=np.int64)
    kern.minimum_degree_order(N, np.ascontiguousarray(I, dtype=np.int64),
                              np.ascontiguousarray(J, dtype=np.int64), order)
    return order


class KktStructure:
    """The reduced KKT matrix's fixed pattern, ordering and symbolic factorization.

    Parameters
    ----------
    P
        Upper triangle of the cost's Hessian, CSC, shape (n, n): its pattern is final.
    A
        Constraint matrix, CSC, shape (m, n): its pattern is final.
    equality
        Boolean mask of the rows of ``A`` that are equalities (``l == u`` at every solve),
        shape (m,).

    Attributes
    ----------
    n, m, ne
        Variables, rows of ``A``, equality rows.
    nnz_L
        Non-zeros of the factor ``L`` (the ordering's fill).
    ellipsoid
        ``(cols, s_col, L)``: the exact terminal constraint ``||L^T (z[cols] - c)|| <= alpha +
        z[s_col]`` the solves may add (``s_col = -1``: no slack); its block of ``K`` joins the
        pattern. ``None``: none.
    """

    # the symbolic part (shared by every structure of the pattern, see _symbolic)
    n: int
    m: int
    ne: int
    nnz_L: int
    soc_s: int
    eq_index: np.ndarray
    is_eq: np.ndarray
    iperm: np.ndarray
    Kp: np.ndarray
    Ki: np.ndarray
    P_pos: np.ndarray
    E_pos: np.ndarray
    pair_row: np.ndarray
    pair_a: np.ndarray
    pair_b: np.ndarray
    pair_pos: np.ndarray
    diag_pos: np.ndarray
    soc_cols: np.ndarray
    soc_pos: np.ndarray
    sign: np.ndarray
    Lp: np.ndarray
    Li: np.ndarray
    rp: np.ndarray
    rc: np.ndarray
    rstart: np.ndarray
    rpos: np.ndarray
    P_indptr: np.ndarray
    P_indices: np.ndarray
    A_indptr: np.ndarray
    A_indices: np.ndarray

    def __init__(self, P: sp.csc_matrix, A: sp.csc_matrix, equality: np.ndarray,
                 ellipsoid: tuple[np.ndarray, int, FloatArray] | None = None) -> None:
        P, A = sp.csc_matrix(P), sp.csc_matrix(A)
        n, m = P.shape[0], A.shape[0]
        eq = np.asarray(equality, dtype=bool)
        if A.shape[1] != n or eq.shape != (m,):
            raise ConfigError(f"KKT: P {P.shape}, A {A.shape}, equality {eq.shape}: "
                              "expected (n, n), (m, n), (m,)")
        cols = np.zeros(0, np.int64) if ellipsoid is None else np.asarray(ellipsoid[0], np.int64)
        s_col = -1 if ellipsoid is None else int(ellipsoid[1])
        key = _digest(P, A, eq, cols, s_col)
        symbolic = _SYMBOLIC.get(key)
        if symbolic is None:
            symbolic = _symbolic(P, A, eq, cols, s_col)
            _SYMBOLIC[key] = symbolic
            while len(_SYMBOLIC) > _SYMBOLIC_MAX:
                _SYMBOLIC.popitem(last=False)
        else:
            _SYMBOLIC.move_to_end(key)
        self.__dict__.update(symbolic)  # shared with every structure of this pattern: read only
        # this structure's own arrays, written by the solves
        N = self.n + self.ne
        self.Kx, self.Kx0 = np.zeros(self.Ki.size), np.zeros(self.Ki.size)
        self.pair_val = np.zeros(self.pair_pos.size)
        self.Lx, self.D, self.Dinv = np.zeros(self.Li.size), np.zeros(N), np.zeros(N)
        self.Vm, self.Vn, self.Ve = np.zeros((16, m)), np.zeros((2, n)), np.zeros((3, self.ne))
        self.b = np.zeros(N)
        self.hu, self.hl = np.zeros(m, dtype=np.bool_), np.zeros(m, dtype=np.bool_)
        k_soc = self.soc_cols.size
        kc = k_soc + 1 if k_soc else 0  # the cone's dimension
        #: the cone's slack, multiplier and their work vectors; its scaling's matrices
        self.soc_work, self.soc_H = np.zeros((14, kc)), np.zeros((4, kc, kc))
        self.soc_Lt = (np.zeros((0, 0)) if ellipsoid is None
                       else np.ascontiguousarray(np.asarray(ellipsoid[2], dtype=float).T))

    def kernel(self) -> BoundKernel:
        """:func:`~ltv_mpc.solvers.ipm_kernels.ipm_solve` with this structure bound."""
        return BoundKernel(kern.ipm_solve, self.n, self.ne, self.P_indptr, self.P_indices,
                           self.A_indptr, self.A_indices, self.is_eq, self.eq_index, self.Kp,
                           self.Ki, self.Kx, self.Kx0, self.pair_val, self.Lp, self.Li,
                           self.Lx, self.D, self.Dinv, self.rp, self.rc, self.rstart,
                           self.rpos, self.sign, self.iperm, self.P_pos,
                           self.E_pos, self.pair_row, self.pair_a, self.pair_b, self.pair_pos,
                           self.diag_pos, self.Vm, self.Vn, self.Ve, self.b, self.hu, self.hl,
                           self.soc_cols, self.soc_s, self.soc_Lt, self.soc_pos, self.soc_work,
                           self.soc_H, checked=7)


#: The symbolic part of each KKT pattern seen in this process (ordering, factor pattern, index
#: maps), by the pattern's digest: a controller set up again (a reset, a rebuilt layout, the
#: soft QP's controller, the next run of a campaign) skips the ordering. Its arrays are shared
#: and never written; the oldest entries go first.
_SYMBOLIC: OrderedDict[bytes, dict[str, Any]] = OrderedDict()
_SYMBOLIC_MAX = 64


def _digest(P: sp.csc_matrix, A: sp.csc_matrix, eq: np.ndarray, cols: np.ndarray,
            s_col: int) -> bytes:
    h = hashlib.sha256()
    for part in (np.array(P.shape + A.shape + (s_col,), np.int64), P.indptr, P.indices,
                 A.indptr, A.indices, eq, cols):
        h.update(np.ascontiguousarray(part).tobytes())
        h.update(b"|")
    return h.digest()


def _symbolic(P: sp.csc_matrix, A: sp.csc_matrix, eq: np.ndarray, soc_cols: np.ndarray,
              soc_s: int) -> dict[str, Any]:
    """The read-only part of a :class:`KktStructure` (see its docstring)."""
    n, m = P.shape[0], A.shape[0]
    eq_rows = np.flatnonzero(eq)
    ne = int(eq_rows.size)
    N = n + ne
    eq_index = np.zeros(m, dtype=np.int64)
    eq_index[eq_rows] = np.arange(ne)
    is_eq = np.ascontiguousarray(eq, dtype=np.bool_)
    P_cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(P.indptr))
    A_cols = np.repeat(np.arange(n, dtype=np.int64), np.diff(A.indptr))
    A_rows = A.indices.astype(np.int64)
    by_row = np.lexsort((A_cols, A_rows)).astype(np.int64)  # entries by (row, column)
    row_ptr = np.zeros(m + 1, dtype=np.int64)
    row_ptr[1:] = np.cumsum(np.bincount(A_rows, minlength=m))
    count = kern.row_pair_count(row_ptr, is_eq)
    pair_row, pair_a, pair_b = (np.empty(count, np.int64) for _ in range(3))
    kern.row_pairs(row_ptr, by_row, is_eq, pair_row, pair_a, pair_b)
    # every entry (i, j) of K that can be non-zero, in KKT numbering (variables, then the
    # equalities' multipliers): P, the diagonal, the exact terminal block, E, the A_I^T W A_I
    block = np.concatenate([soc_cols, [soc_s] if soc_s >= 0 else []]).astype(np.int64)
    ba, bb = (g.ravel() for g in np.meshgrid(block, block, indexing="ij"))
    on_eq = eq[A_rows]
    I = np.concatenate([P.indices, np.arange(N), ba, n + eq_index[A_rows[on_eq]],
                        A_cols[pair_a]]).astype(np.int64)
    J = np.concatenate([P_cols, np.arange(N), bb, A_cols[on_eq], A_cols[pair_b]]).astype(np.int64)
    iperm = np.empty(N, dtype=np.int64)
    iperm[minimum_degree(N, I, J)] = np.arange(N)
    pi, pj = iperm[I], iperm[J]
    keys = np.unique(np.maximum(pi, pj) * N + np.minimum(pi, pj))  # CSC order: column, row
    Ki = (keys % N).astype(np.int64)
    Kp = np.zeros(N + 1, dtype=np.int64)
    Kp[1:] = np.cumsum(np.bincount(keys // N, minlength=N))

    def position(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Positions in K's CSC data of the entries (i, j), KKT numbering."""
        a, b = iperm[i], iperm[j]
        return np.searchsorted(keys, np.maximum(a, b) * N + np.minimum(a, b)).astype(np.int64)

    E_pos = np.full(A.nnz, -1, dtype=np.int64)
    E_pos[on_eq] = position(n + eq_index[A_rows[on_eq]], A_cols[on_eq])
    k_soc = soc_cols.size
    soc_pos = np.zeros((k_soc + 1, k_soc + 1), dtype=np.int64)
    soc_pos[:block.size, :block.size] = position(ba, bb).reshape(block.size, block.size)
    sign = np.ones(N)
    sign[iperm[n:]] = -1.0
    diag = np.arange(N, dtype=np.int64)
    # symbolic factorization
    parent, Lnz = np.empty(N, np.int64), np.empty(N, np.int64)
    kern.etree(N, Kp, Ki, parent, Lnz, np.empty(N, np.int64))
    Lp = np.zeros(N + 1, dtype=np.int64)
    Lp[1:] = np.cumsum(Lnz)
    Li = np.empty(int(Lp[-1]), dtype=np.int64)
    row_count = np.empty(N, np.int64)
    kern.row_patterns(N, Kp, Ki, parent, Lp, Li, row_count, np.empty(N, np.int64),
                      np.empty(N, np.int64))
    col_of = np.repeat(np.arange(N), Lnz)
    by_k = np.lexsort((col_of, Li))
    rp = np.zeros(N + 1, dtype=np.int64)
    rp[1:] = np.cumsum(row_count)
    rc = col_of[by_k]
    index = {"eq_index": eq_index, "iperm": iperm, "Kp": Kp, "Ki": Ki,
             "P_pos": position(P.indices, P_cols), "pair_row": pair_row, "pair_a": pair_a,
             "pair_b": pair_b, "pair_pos": position(A_cols[pair_a], A_cols[pair_b]),
             "diag_pos": np.searchsorted(keys, diag * N + diag), "soc_cols": soc_cols,
             "soc_pos": soc_pos, "Lp": Lp, "Li": Li, "rp": rp, "rc": rc, "rstart": Lp[rc],
             "rpos": by_k, "P_indptr": P.indptr, "P_indices": P.indices, "A_indptr": A.indptr,
             "A_indices": A.indices}
    # unsigned for the numeric kernels (kern.INDEX); E_pos keeps its -1 (no position)
    largest = max(N + 1, m + 1, Li.size, keys.size, A.nnz + 1, P.nnz + 1)
    if largest > np.iinfo(kern.INDEX).max:
        raise ConfigError(f"KKT: {largest} entries, expected at most "
                          f"{np.iinfo(kern.INDEX).max} (kern.INDEX)")
    out: dict[str, Any] = {name: np.ascontiguousarray(a, dtype=kern.INDEX)
                           for name, a in index.items()}
    out.update({"n": n, "m": m, "ne": ne, "is_eq": is_eq.copy(), "E_pos": E_pos,
                "soc_s": int(soc_s), "sign": sign, "nnz_L": int(Li.size)})
    return out


def equality_rows(problem: QPProblem) -> np.ndarray:
    """The MPC QP's equality rows: the initial state and the dynamics."""
    lay = problem.layout
    eq = np.zeros(lay.m, dtype=bool)
    eq[np.ravel(lay.rows_init)] = True
    eq[np.ravel(lay.rows_dyn)] = True
    return eq


def _settings(given: Mapping[str, Any], defaults: Mapping[str, Any],
              field: str = "solver_settings") -> dict[str, Any]:
    """``defaults`` overridden by ``given``, each value checked (``field`` names the mapping
    in the errors)."""
    out = dict(defaults)
    for key, value in given.items():
        if key not in defaults:
            raise bad_value(f"{field} key", key, f"one of {', '.join(defaults)}")
        out[key] = value
    for key in ("eps", "delta", "initial_slack", "initial_dual", "warm_slack_floor",
                "warm_dual_floor", "warm_mu"):
        if key not in out:
            continue
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 < v < math.inf:
            raise bad_value(f"{field}[{key!r}]", v, "a positive finite number")
    if "eps_infeasible" in out:
        v = out["eps_infeasible"]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0 <= v < math.inf:
            raise bad_value(f"{field}['eps_infeasible']", v, "a finite number >= 0")
    if "warm_start" in out and not isinstance(out["warm_start"], bool):
        raise bad_value(f"{field}['warm_start']", out["warm_start"], "true or false")
    for key in ("max_iter", "admm_budget", "ipm_hold_after", "ipm_hold_after_setup"):
        if key not in out:
            continue
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
            raise bad_value(f"{field}[{key!r}]", v, "an integer >= 1")
    for key in ("ipm_hold", "ipm_hold_max"):
        if key not in out:
            continue
        v = out[key]
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise bad_value(f"{field}[{key!r}]", v, "an integer >= 0")
    return out


class InteriorPoint:
    """The interior point on one QP's pattern: set up once, solve the current values.

    With cutting planes (``problem.terminal_ellipsoid`` set at :meth:`setup`) it takes the
    terminal ellipsoid exactly, in place of the cut rows: one solve, where the cuts would be
    added and re-solved.

    Parameters
    ----------
    settings
        :data:`IPM_DEFAULTS` keys.
    """

    def __init__(self, settings: Mapping[str, Any]) -> None:
        self.settings = dict(settings)
        self.structure: KktStructure | None = None
        self._kernel: BoundKernel | None = None
        self._y, self._x, self._y_warm = np.zeros(0), np.zeros(0), np.zeros(0)
        self._l, self._u, self._c = np.zeros(0), np.zeros(0), np.zeros(0)
        #: the terminal cone's multiplier (kc,): of the last solve, the next warm start's
        self._lc = np.zeros(0)
        self._exact = False

    def setup(self, problem: QPProblem) -> None:
        """Build the KKT structure of ``problem``'s pattern."""
        lay = problem.layout
        ell = problem.terminal_ellipsoid
        self._exact = ell is not None and lay.rows_term.size > 0
        exact = (lay.x_cols[-1], int(lay.s_col), ell.L) if self._exact and ell else None
        self.structure = KktStructure(lay.P, lay.A, equality_rows(problem), ellipsoid=exact)
        self._kernel = self.structure.kernel()
        self._y, self._x, self._y_warm = np.zeros(lay.m), np.zeros(lay.n), np.zeros(lay.m)
        self._l, self._u = np.zeros(lay.m), np.zeros(lay.m)
        self._c, self._c_origin = np.zeros(lay.nx), np.zeros(lay.nx)
        self._xN = np.ascontiguousarray(lay.x_cols[-1], dtype=np.int64)
        self._lc = np.zeros(self.structure.soc_work.shape[1])
        # load (or compile) the kernel now, not at the first QP OSQP leaves unsolved
        self._call(problem, problem.q, np.maximum(problem.l, -OSQP_INFTY),
                   np.minimum(problem.u, OSQP_INFTY), 0)

    def solve(self, problem: QPProblem, q: FloatArray, l: FloatArray, u: FloatArray,
              x0: FloatArray | None, origin: FloatArray | None = None,
              y0: FloatArray | None = None) -> tuple[int, int, FloatArray, FloatArray]:
        """``(status code, iterations, x, y)`` of the QP with ``problem``'s matrices and these
        vectors (in deviations from ``origin`` when given), from the primal ``x0`` (zeros when
        ``None``) and, with the ``warm_start`` setting, the multipliers ``y0`` (the rows of
        ``A``, OSQP's sign convention; cold when ``None``); ``x`` and ``y`` are new arrays."""
        assert self._kernel is not None, "setup() must be called before solve()"
        s = self.settings
        x = self._x
        if x0 is None:
            x[:] = 0.0
        else:
            x[:] = x0
        warm = y0 is not None and bool(s["warm_start"])
        if warm:
            self._y_warm[:] = y0
        lay = problem.layout
        ell = problem.terminal_ellipsoid
        alpha = 0.0
        exact = self._exact and ell is not None
        if exact and ell is not None:
            self._l[:], self._u[:] = l, u
            self._l[lay.rows_term], self._u[lay.rows_term] = -OSQP_INFTY, OSQP_INFTY
            l, u = self._l, self._u
            self._c[:] = ell.x_bar
            alpha = float(ell.alpha)
            if origin is not None:
                self._c -= np.take(origin, self._xN, out=self._c_origin)
                alpha += float(origin[lay.s_col])
        status, iterations = self._call(problem, q, l, u, int(s["max_iter"]), exact, alpha, warm)
        if status != kern.SOLVED:
            self._lc[:] = 0.0  # a failed solve's multiplier (huge, tiny, NaN) starts no solve
        return int(status), int(iterations), x.copy(), self._y.copy()

    def _call(self, problem: QPProblem, q: FloatArray, l: FloatArray, u: FloatArray,
              max_iter: int, exact: bool = False, alpha: float = 0.0,
              warm: bool = False) -> tuple[int, int]:
        assert self._kernel is not None
        s, lay = self.settings, problem.layout
        status, iterations = self._kernel(
            lay.P.data, lay.A.data, q, l, u, self._x, self._y, max_iter, float(s["eps"]),
            float(s["delta"]), float(s["initial_slack"]), float(s["initial_dual"]),
            exact, self._c, alpha, warm, self._y_warm, float(s["warm_slack_floor"]),
            float(s["warm_dual_floor"]), float(s["warm_mu"]), self._lc,
            float(s["eps_infeasible"]))
        return int(status), int(iterations)


class IpmBackend:
    """The interior point alone (``solver="ipm"``).

    It sees the QP as OSQP does: in absolute coordinates or, with ``problem.shifted``, in
    deviations from ``problem.origin``. A warm start sets the primal start and, with the
    ``warm_start`` setting, the multipliers' (see :data:`IPM_DEFAULTS`).
    """

    conic = False
    warm_startable = True

    def __init__(self, name: str, settings: Mapping[str, Any]) -> None:
        self.name = name
        self.settings = _settings(settings, IPM_DEFAULTS)
        self._ipm = InteriorPoint(self.settings)
        self._problem: QPProblem | None = None
        self._q, self._l, self._u = np.zeros(0), np.zeros(0), np.zeros(0)
        self._scratch, self._origin = np.zeros(0), np.zeros(0)
        self._x0: FloatArray | None = None
        self._y0: FloatArray | None = None
        self._x0_buffer, self._y0_buffer = np.zeros(0), np.zeros(0)

    def setup(self, problem: QPProblem) -> None:
        """Build the KKT structure and take the current values."""
        self._problem = problem
        self._q, self._l, self._u = (np.empty_like(problem.q), np.empty_like(problem.l),
                                     np.empty_like(problem.u))
        self._scratch, self._origin = np.empty_like(problem.l), np.zeros_like(problem.q)
        self._x0_buffer, self._y0_buffer = np.zeros_like(problem.q), np.zeros_like(problem.l)
        self._x0 = self._y0 = None
        self._ipm.setup(problem)
        self.update(problem)

    def update(self, problem: QPProblem) -> None:
        """Take the current values (the matrices are read at the solve)."""
        if problem.shifted:
            self._origin[:] = problem.origin
            problem.deviation_vectors(OSQP_INFTY, self._q, self._l, self._u, self._scratch)
        else:
            self._origin[:] = 0.0
            self._q[:] = problem.q
            clip_bounds_into(problem.l, problem.u, OSQP_INFTY, self._l, self._u)
        problem.P_changed = problem.A_changed = False

    def warm_start(self, x: FloatArray, y: FloatArray | None) -> None:
        """Start the next solve from ``x`` (absolute, shape (n,)) and, when given, the
        multipliers ``y`` (shape (m,))."""
        self._x0 = np.subtract(x, self._origin, out=self._x0_buffer)
        if y is not None:
            self._y0_buffer[:] = y
            self._y0 = self._y0_buffer

    def bound_margin(self, scale: float) -> float:
        """``eps (1 + |scale|)``: the primal residual the stopping test accepts."""
        return float(self.settings["eps"] * (1.0 + abs(scale)))

    def solve(self) -> SolveResult:
        """Solve; never raises on a failed solve."""
        assert self._problem is not None, "setup() must be called before solve()"
        start = time.perf_counter()
        code, iterations, x, y = self._ipm.solve(
            self._problem, self._q, self._l, self._u, self._x0,
            self._origin if self._problem.shifted else None, self._y0)
        self._x0 = self._y0 = None
        x += self._origin
        status, raw = _STATUS[code]
        return SolveResult(status=checked(status, x), x=x, y=y, iterations=iterations,
                           solve_ms=1e3 * (time.perf_counter() - start), raw_status=raw)


class HybridBackend(OsqpBackend):
    """OSQP up to ``admm_budget`` iterations, then the interior point (``solver="osqp_ipm"``).

    ``settings`` are OSQP's (its ``max_iter``, or ``osqp_max_iter`` when given, bounds the
    iterations of OSQP continued after a failed interior point; each first OSQP solve stops at
    ``admm_budget``, which :attr:`settings` records as OSQP's ``max_iter``, beside
    ``osqp_max_iter``: the recorded settings given back are the same settings), the hybrid's
    (:data:`HYBRID_DEFAULTS`; ``ipm_hold_max`` at least ``ipm_hold``) and the interior
    point's under the key ``"ipm"`` (a mapping of :data:`IPM_DEFAULTS` keys). ``iterations``
    of a result counts both solvers' iterations; ``ipm_solves`` counts the interior point's
    solves (handed over or held).
    """

    def __init__(self, name: str, settings: Mapping[str, Any]) -> None:
        given = dict(settings)
        ipm = given.pop("ipm", {})
        if not isinstance(ipm, Mapping):
            raise bad_value("solver_settings['ipm']", ipm, "a mapping of interior-point settings")
        own = _settings({k: given.pop(k) for k in list(given) if k in HYBRID_DEFAULTS},
                        HYBRID_DEFAULTS)
        if own["ipm_hold"] > 0 and own["ipm_hold_max"] < own["ipm_hold"]:
            raise bad_value("solver_settings['ipm_hold_max']", own["ipm_hold_max"],
                            f"an integer >= ipm_hold ({own['ipm_hold']})")
        # OSQP's own limit: "osqp_max_iter" (as the run records it) or OSQP's "max_iter"
        key = "osqp_max_iter" if "osqp_max_iter" in given else "max_iter"
        osqp_max_iter = given.pop("osqp_max_iter", given.get("max_iter",
                                                             DEFAULT_SETTINGS["max_iter"]))
        if isinstance(osqp_max_iter, bool) or not isinstance(osqp_max_iter, int) \
                or osqp_max_iter < 1:
            raise bad_value(f"solver_settings[{key!r}]", osqp_max_iter, "an integer >= 1")
        budget = min(int(own["admm_budget"]), osqp_max_iter)
        super().__init__(name, {**given, "max_iter": budget})
        # the budget in effect (at most OSQP's max_iter), and OSQP's max_iter for the ADMM on
        self.settings = {**self.settings, **own, "admm_budget": budget,
                         "osqp_max_iter": osqp_max_iter,
                         "ipm": _settings(ipm, IPM_DEFAULTS, "solver_settings['ipm']")}
        self._ipm = InteriorPoint(self.settings["ipm"])
        self._deadline: float | None = None
        self.ipm_solves = 0
        self._x_warm, self._y_warm = np.zeros(0), np.zeros(0)
        self._warm_given = False
        self._hold = self._hold_left = self._streak = 0
        #: no hold yet and no QP OSQP solved since the set-up: ipm_hold_after_setup applies
        self._fresh = True
        self._failed: tuple[int, str, float] = (0, "", 0.0)
        #: OSQP's workspace is brought up to date only when OSQP runs (a held step skips it):
        #: whether it lags, and the matrices changed since it was last updated
        self._stale = False
        self._stale_P = self._stale_A = False
        self._osqp_warm: tuple[FloatArray, FloatArray | None] | None = None

    own_keys = ("ipm", "osqp_max_iter", *HYBRID_DEFAULTS)

    def _new_solver(self, problem: QPProblem) -> Any:
        own = self.own_keys
        settings = self.settings
        self.settings = {k: v for k, v in settings.items() if k not in own}
        try:
            return super()._new_solver(problem)
        finally:
            self.settings = settings

    def setup(self, problem: QPProblem) -> None:
        """OSQP's workspace and the interior point's KKT structure."""
        super().setup(problem)
        self._ipm.setup(problem)
        self._deadline = None  # as OSQP's own limit after its setup
        self._x_warm, self._y_warm = np.zeros_like(problem.q), np.zeros_like(problem.l)
        self._warm_given = False
        self._hold = self._hold_left = self._streak = 0
        self._fresh = True
        self._stale = self._stale_P = self._stale_A = False
        self._osqp_warm = None

    def update(self, problem: QPProblem) -> None:
        """Take the current values; OSQP's workspace gets them when OSQP next runs."""
        self._q_sent = self._shift(problem)
        self._stale = True
        self._stale_P |= problem.P_changed
        self._stale_A |= problem.A_changed
        problem.P_changed = problem.A_changed = False

    def _run_osqp(self) -> SolveResult:
        """OSQP's solve, its workspace first brought up to date and its time limit set to what
        is left of the deadline."""
        problem = self._problem
        if self._stale and problem is not None:
            problem.P_changed, problem.A_changed = self._stale_P, self._stale_A
            self._push(problem)
            # a rejected update leaves the flags set: everything goes again next time
            self._stale_P, self._stale_A = problem.P_changed, problem.A_changed
            problem.P_changed = problem.A_changed = False
            self._stale = False
        if self._osqp_warm is not None:
            OsqpBackend.warm_start(self, *self._osqp_warm)
            self._osqp_warm = None
        if self._deadline is not None:
            OsqpBackend.set_time_limit(self, self._deadline - time.perf_counter())
        return super().solve()

    def warm_start(self, x: FloatArray, y: FloatArray | None) -> None:
        """Start OSQP from ``(x, y)`` (``x`` absolute), and a held interior point too.

        OSQP gets it after its workspace's update (:meth:`_run_osqp`): an update of its
        matrices rescales the problem, and with it a warm start given before.
        """
        self._osqp_warm = (x, y)
        if y is not None and self._x_warm.size == x.size:
            if self._shifted:
                np.subtract(x, self._origin, out=self._x_warm)
            else:
                self._x_warm[:] = x
            self._y_warm[:] = y
            self._warm_given = True

    def set_time_limit(self, seconds: float | None) -> None:
        """Limit the next solves to ``seconds`` from now; ``None``: no limit.

        OSQP gets the limit; the interior point does not start past it (it checks no clock
        while it iterates: a step can overrun the deadline by one interior-point solve, which
        :class:`~ltv_mpc.solvers.budget.BudgetedBackend` then counts as a time limit), and OSQP
        continued after it gets what is left.
        """
        self._deadline = None if seconds is None else time.perf_counter() + float(seconds)
        if seconds is None:
            super().set_time_limit(None)  # OSQP gets a limit when it runs (_run_osqp)

    def _budget(self) -> int:
        return min(int(self.settings["admm_budget"]), int(self.settings["osqp_max_iter"]))

    def solve(self) -> SolveResult:
        """OSQP within its budget; the interior point when OSQP stops there unsolved (at the
        iteration limit, or only "solved inaccurate", or with an inaccurate infeasibility
        verdict), warm from OSQP's iterate; and should the interior point fail too, OSQP on
        from its own iterate up to ``osqp_max_iter`` (or, after an infeasibility verdict, that
        verdict). An infeasibility certificate of the interior point's is the result (primal
        infeasible; the hold ends), and so is its stall (maximum iterations, see
        :data:`~ltv_mpc.solvers.ipm_kernels.STALLED`). For ``ipm_hold`` solves after the
        interior point took over, it goes straight to the interior point, warm from the warm
        start given; should that fail, OSQP solves the QP (within its budget, then on up to
        ``osqp_max_iter``) and the hold ends."""
        start = time.perf_counter()
        holding = self._hold_left > 0
        held = holding and self._warm_given and self._problem is not None and (
            self._deadline is None or start < self._deadline)
        if holding and not held:  # no warm start (a reset) or no time: the hold ends
            self._end_hold()
        if held:
            self._hold_left -= 1
            self._warm_given = False
            got = self._interior(None, self._x_warm, self._y_warm, start, "held")
            if got is not None:
                if got.status is not SolveStatus.SOLVED:
                    self._end_hold()  # infeasible: OSQP tries the next QP first
                return got
            self._end_hold()
        probe = self._hold > 0  # OSQP's first try since the hold's last held solve
        self._warm_given = False
        first = self._run_osqp()
        handed = (first.status is not SolveStatus.SOLVED and first.iterations >= self._budget()
                  and first.status is not SolveStatus.TIME_LIMIT and first.status is not
                  SolveStatus.FAILED)
        if not handed or self._problem is None:
            if first.status is SolveStatus.SOLVED:
                self._fresh = False  # OSQP solved a QP: the workspace is no longer new
            self._end_hold()  # solved by OSQP, or a result that is no handover
            return first
        if held:  # the interior point has just failed on this QP: OSQP goes on
            return self._admm_on(first, self._failed[0], self._failed[1], start,
                                 self._failed[2])
        if self._deadline is not None and time.perf_counter() >= self._deadline:
            self._end_hold()
            return first  # the budget is spent: no interior point (the status is not SOLVED)
        x0 = None
        if first.x is not None:
            x0 = np.subtract(first.x, self._origin, out=self._x_warm) if self._shifted \
                else first.x
        got = self._interior(first, x0, first.y, start,
                             f"after {first.iterations} ADMM iterations")
        if got is not None:
            if got.status is SolveStatus.SOLVED:
                self._handed_over(probe)
            else:
                self._end_hold()
            return got
        self._end_hold()
        if first.status in (SolveStatus.PRIMAL_INFEASIBLE, SolveStatus.DUAL_INFEASIBLE):
            return first  # the interior point does not contradict OSQP's verdict
        return self._admm_on(first, self._failed[0], self._failed[1], start, self._failed[2])

    def _handed_over(self, probe: bool) -> None:
        """A QP OSQP left to the interior point, which solved it: after ``ipm_hold_after`` in
        a row (``ipm_hold_after_setup`` before the first hold and before any QP OSQP solved
        since the set-up), hold ``ipm_hold`` solves; after a probe that OSQP failed, twice as
        long as the last hold, up to ``ipm_hold_max``."""
        base, cap = int(self.settings["ipm_hold"]), int(self.settings["ipm_hold_max"])
        after = int(self.settings["ipm_hold_after_setup" if self._fresh else "ipm_hold_after"])
        self._streak += 1
        if probe:
            self._hold = min(2 * self._hold, cap)
        elif self._streak >= after:
            self._hold = base
        self._hold_left = self._hold
        if self._hold:
            self._fresh = False

    def _end_hold(self) -> None:
        self._hold = self._hold_left = self._streak = 0

    def _interior(self, first: SolveResult | None, x0: FloatArray | None,
                  y0: FloatArray | None, start: float, how: str) -> SolveResult | None:
        """The interior point from ``(x0, y0)`` (deviations when shifted): its result (solved,
        primal infeasible with its certificate, or stalled), or ``None`` when it failed (its
        iterations, raw status and time then in ``_failed``)."""
        assert self._problem is not None
        t_ipm = time.perf_counter()
        code, iterations, x, y = self._ipm.solve(self._problem, self._q_sent, self._l,
                                                 self._u, x0,
                                                 self._origin if self._shifted else None, y0)
        ipm_ms = 1e3 * (time.perf_counter() - t_ipm)
        self.ipm_solves += 1
        status, raw = _STATUS[code]
        if self._shifted:
            x += self._origin
        # its multipliers a certificate of infeasibility; or a stall, the QP infeasible to
        # within about its tolerance (no certificate): ADMM on would only find a point that
        # breaks a bound by as much, where the controller can take the soft QP
        verdict = status is SolveStatus.PRIMAL_INFEASIBLE or code == kern.STALLED
        if not verdict and not checked(status, x).usable:
            self._failed = (iterations, raw, ipm_ms)
            return None
        admm = 0 if first is None else max(first.iterations, 0)
        return SolveResult(status=status if verdict else SolveStatus.SOLVED, x=x, y=y,
                           iterations=admm + iterations,
                           solve_ms=1e3 * (time.perf_counter() - start),
                           raw_status=f"interior point {how}: {raw}",
                           solver_ms=(0.0 if first is None else first.solver_ms) + ipm_ms)

    def _admm_on(self, first: SolveResult, ipm_iterations: int, ipm_raw: str,
                 start: float, ipm_ms: float) -> SolveResult:
        """OSQP continued warm from its last iterate with the rest of ``osqp_max_iter`` (and of
        the time limit)."""
        rest = int(self.settings["osqp_max_iter"]) - max(first.iterations, 0)
        left = None if self._deadline is None else self._deadline - time.perf_counter()
        if rest <= 0 or (left is not None and left <= 0.0):
            return first
        self._set_max_iter(rest)
        if left is not None:
            OsqpBackend.set_time_limit(self, left)
        try:
            if first.x is not None:
                OsqpBackend.warm_start(self, first.x, first.y)
            again = super().solve()
        finally:
            self._set_max_iter(self._budget())
        return SolveResult(status=again.status, x=again.x, y=again.y,
                           iterations=max(first.iterations, 0) + ipm_iterations
                           + max(again.iterations, 0),
                           solve_ms=1e3 * (time.perf_counter() - start),
                           raw_status=f"interior point: {ipm_raw}; ADMM on: {again.raw_status}",
                           solver_ms=first.solver_ms + ipm_ms + again.solver_ms)

    def _set_max_iter(self, max_iter: int) -> None:
        assert self._solver is not None
        if self._ext is not None:
            self._solver.settings.max_iter = max_iter
            self._ext.update_settings(self._solver.settings)
        else:
            self._solver.update_settings(max_iter=max_iter)


def backend_infos() -> tuple[BackendInfo, ...]:
    """``ipm`` and ``osqp_ipm``."""
    return (BackendInfo(name="ipm", factory=lambda n, s: IpmBackend(n, s), module="numba",
                        extra=None, conic=False, package="numba"),
            BackendInfo(name="osqp_ipm", factory=lambda n, s: HybridBackend(n, s),
                        module="osqp", extra="osqp", conic=False))
