"""Any solver qpsolvers knows, on the linear (polytopic) form of the QP.

qpsolvers takes ``min 1/2 z'Pz + q'z  s.t.  G z <= h, A z = b, lb <= z <= ub`` and keeps no
workspace between calls, so this path rebuilds its inputs every step (about a millisecond of
overhead): it is the one-flag swap for comparing solvers, not the fast path (``osqp``). The QP
is passed in ``dz = z - problem.origin`` (see :class:`~ltv_mpc.qp.assemble.QPProblem`), so the
solvers' relative tolerances can be made not to grow with the distance from the origin.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping
from dataclasses import replace
from typing import Any

import numpy as np
import scipy.sparse as sp

from ltv_mpc.errors import ConfigError, abbreviated, bad_value
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.solvers.base import BackendInfo, SolveResult, SolveStatus, checked

#: qpsolvers backends we support and test: the module each imports, and the extra of
#: ``ltv-mpc`` that installs it (``None``: no extra, the hint is ``pip install <package>``).
QPSOLVERS_BACKENDS: dict[str, str] = {
    "piqp": "piqp",
    "daqp": "daqp",
    "proxqp": "proxsuite",
    "highs": "highspy",
    "quadprog": "quadprog",
    "scs": "scs",
    "ecos": "ecos",
    "cvxopt": "cvxopt",
    "qpalm": "qpalm",
    "gurobi": "gurobipy",
    "mosek": "mosek",
    "cplex": "cplex",
    "hpipm": "hpipm_python",
    "qpoases": "qpoases",
    "kvxopt": "kvxopt",
    "clarabel_qp": "clarabel",
    "osqp_qpsolvers": "osqp",
}

#: The extras of ``pyproject.toml`` that install a qpsolvers backend (a test checks them).
QPSOLVERS_EXTRAS: dict[str, str] = {
    "piqp": "piqp", "daqp": "daqp", "proxqp": "proxqp", "highs": "highs",
    "quadprog": "quadprog", "scs": "scs", "ecos": "ecos", "clarabel_qp": "clarabel",
    "osqp_qpsolvers": "osqp",
}

#: Solvers that need dense matrices in qpsolvers.
_DENSE = {"quadprog", "daqp", "qpoases", "cvxopt", "kvxopt", "hpipm"}

#: Solvers that reject infinite bounds: their finite box bounds become rows of G.
_FINITE_ONLY = {"ecos"}

#: The qpsolvers name of our backend names (they differ only where ours would clash).
_QPSOLVERS_NAME = {"clarabel_qp": "clarabel", "osqp_qpsolvers": "osqp"}


class QpsolversBackend:
    """A qpsolvers solver behind the common interface."""

    conic = False
    warm_startable = True

    def __init__(self, name: str, settings: Mapping[str, Any]) -> None:
        self.name = name
        self.solver_name = _QPSOLVERS_NAME.get(name, name)
        self.settings = dict(settings)
        self._problem: QPProblem | None = None
        self._initvals: FloatArray | None = None
        self._origin = np.zeros(0)
        self._settings_checked = False

    def setup(self, problem: QPProblem) -> None:
        """Record the structure: which rows are equalities, bounds on one variable, or general."""
        lay = problem.layout
        self._problem = problem
        self._origin = problem.origin.copy()
        self._eq = np.concatenate([lay.rows_init, lay.rows_dyn.ravel()])
        general = [lay.rows_norm.ravel(), lay.rows_term]
        if lay.soft_cols.size:  # the soft QP: the state rows hold their slacks too
            general.insert(0, lay.rows_xbox.ravel())
            box_rows = np.concatenate([lay.rows_ubox.ravel(), [lay.row_slack], lay.rows_soft])
            box_cols = np.concatenate([lay.u_cols.ravel(), [lay.s_col], lay.soft_cols])
        else:
            box_rows = np.concatenate([lay.rows_xbox.ravel(), lay.rows_ubox.ravel(),
                                       [lay.row_slack]])
            box_cols = np.concatenate([lay.x_cols[1:, lay.xbox_index].ravel(),
                                       lay.u_cols.ravel(), [lay.s_col]])
        self._box = (box_rows.astype(np.int64), box_cols.astype(np.int64))
        self._general = np.concatenate(general).astype(np.int64)
        self._refresh_P(problem)
        problem.P_changed = problem.A_changed = False
        if self.settings and not self._settings_checked:
            self._check_settings()
            self._settings_checked = True

    def _check_settings(self) -> None:
        """Refuse, at set-up, settings with which the solver raises where it runs without them.

        qpsolvers forwards the settings to the solver at every solve; a bad one would otherwise
        turn every step into a failed solve (a fallback) instead of one error naming it.
        """
        unknown = _unknown_setting(self.solver_name, list(self.settings))
        if unknown is not None:
            raise bad_value("solver_settings key", unknown[0], unknown[1])
        if self._trial({}) is not None:
            return  # the solver fails on this QP whatever the settings: not theirs to answer
        for key, value in self.settings.items():
            if (error := self._trial({key: value})) is not None:
                raise bad_value(f"solver_settings[{key!r}]", value,
                                f"a setting {self.solver_name} accepts ({abbreviated(error)})")
        if (error := self._trial(self.settings)) is not None:
            raise ConfigError(f"solver_settings: {self.solver_name} rejected them "
                              f"({abbreviated(error)})")

    def _trial(self, settings: Mapping[str, Any]) -> str | None:
        """The error of one solve of the current QP with ``settings`` (``None``: no error)."""
        import qpsolvers

        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                qpsolvers.solve_problem(qpsolvers.Problem(**self._matrices()),
                                        solver=self.solver_name, **settings)
        except Exception as exc:  # noqa: BLE001 - any refusal counts
            return f"{type(exc).__name__}: {exc}".splitlines()[0]
        return None

    def _refresh_P(self, problem: QPProblem) -> None:
        P = problem.layout.P
        full = (P + sp.triu(P, k=1).T).tocsc()
        self._P = full.toarray() if self.solver_name in _DENSE else full

    def update(self, problem: QPProblem) -> None:
        """Nothing to send: the matrices are read at solve time (the origin is kept now)."""
        self._origin = problem.origin.copy()
        if problem.P_changed:
            self._refresh_P(problem)
        problem.P_changed = problem.A_changed = False

    def bound_margin(self, scale: float) -> float:
        """``1e-6 (1 + |scale|)``: the order of the primal tolerances of qpsolvers' interior-point
        and active-set backends (their own settings are not read here)."""
        return 1e-6 * (1.0 + abs(scale))

    def warm_start(self, x: FloatArray, y: FloatArray | None) -> None:
        """Primal initial guess for solvers that take one (``x`` absolute, shape (n,))."""
        self._initvals = x - self._origin

    def _matrices(self) -> dict[str, Any]:
        prob = self._problem
        assert prob is not None, "setup() must be called before solve()"
        A = prob.layout.A.tocsr()
        dense = self.solver_name in _DENSE
        # in deviations from the origin: rows l - A o <= A dz <= u - A o, cost gradient q + P o
        m = prob.layout.m
        q, l_dev, u_dev = np.empty(prob.layout.n), np.empty(m), np.empty(m)
        shifted = replace(prob, origin=self._origin)
        shifted.deviation_vectors(np.inf, q, l_dev, u_dev, np.empty(m))
        lb = np.full(prob.layout.n, -np.inf)
        ub = np.full(prob.layout.n, np.inf)
        rows, cols = self._box
        # a box row on one variable: A dz = dz[col] (its coefficient is 1)
        lb[cols] = l_dev[rows]
        ub[cols] = u_dev[rows]
        g = self._general
        up = g[np.isfinite(u_dev[g])]
        lo = g[np.isfinite(l_dev[g])]
        G = sp.vstack([A[up], -A[lo]]).tocsc()
        h = np.concatenate([u_dev[up], -l_dev[lo]])
        if self.solver_name in _FINITE_ONLY:
            eye = sp.identity(prob.layout.n, format="csr")
            fin_u = np.flatnonzero(np.isfinite(ub))
            fin_l = np.flatnonzero(np.isfinite(lb))
            G = sp.vstack([G, eye[fin_u], -eye[fin_l]]).tocsc()
            h = np.concatenate([h, ub[fin_u], -lb[fin_l]])
        bounds = {} if self.solver_name in _FINITE_ONLY else {"lb": lb, "ub": ub}
        Aeq = A[self._eq].tocsc()
        return {"P": self._P, "q": q, "G": G.toarray() if dense else G, "h": h,
                "A": Aeq.toarray() if dense else Aeq, "b": u_dev[self._eq], **bounds}

    def solve(self) -> SolveResult:
        """Solve through ``qpsolvers.solve_problem``; never raises on a failed solve."""
        import qpsolvers

        start = time.perf_counter()
        try:
            problem = qpsolvers.Problem(**self._matrices())
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(problem, solver=self.solver_name,
                                              initvals=self._initvals, **self.settings)
        except Exception as exc:  # noqa: BLE001 - any solver fault becomes a status
            return SolveResult(status=SolveStatus.FAILED, x=None, y=None, iterations=-1,
                               solve_ms=1e3 * (time.perf_counter() - start),
                               raw_status=f"exception: {type(exc).__name__}: {exc}")
        elapsed = 1e3 * (time.perf_counter() - start)
        x = None if sol.x is None else np.asarray(sol.x, dtype=float) + self._origin
        status = SolveStatus.SOLVED if sol.found else SolveStatus.FAILED
        iterations = _iterations(sol.extras)
        return SolveResult(status=checked(status, x), x=x, y=None, iterations=iterations,
                           solve_ms=elapsed, raw_status="found" if sol.found else "not found")


def _unknown_setting(solver: str, keys: list[str]) -> tuple[str, str] | None:
    """The first of ``keys`` that ``solver`` does not know, with what is expected, for the
    solvers whose qpsolvers interface drops an unknown setting without a word (PIQP: the
    fields of its settings object; HiGHS: the options it accepts); ``None`` when all are
    known, or for the other solvers, which reject an unknown setting themselves (the trial
    solves of :meth:`QpsolversBackend._check_settings`)."""
    if solver == "piqp":
        import piqp

        fields = piqp.SparseSolver().settings
        known = sorted(name for name in dir(fields) if not name.startswith("_"))
        for key in keys:
            if key not in known:
                return key, f"one of piqp's settings: {', '.join(known)}"
    if solver == "highs":
        import highspy

        highs = highspy.Highs()
        highs.setOptionValue("output_flag", False)  # no message for the unknown one
        for key in keys:
            if highs.getOptionValue(key)[0] != highspy.HighsStatus.kOk:
                return key, "a HiGHS option name (see the HiGHS options documentation)"
    return None


def _iterations(extras: Mapping[str, Any]) -> int:
    """Best-effort iteration count from a solver's extras."""
    for key in ("iter", "iterations", "iter_count", "num_iter", "nit"):
        value = extras.get(key) if isinstance(extras, Mapping) else None
        if isinstance(value, int | np.integer):
            return int(value)
    info = extras.get("info") if isinstance(extras, Mapping) else None
    for attr in ("iter", "iterations", "num_iter"):
        if info is not None and hasattr(info, attr):
            return int(getattr(info, attr))
    return -1


def backend_infos() -> tuple[BackendInfo, ...]:
    """Every qpsolvers backend we support, with its extra (or its package when it has none)."""
    return tuple(BackendInfo(name=name, factory=QpsolversBackend, module=module,
                             extra=QPSOLVERS_EXTRAS.get(name), conic=False, package=module)
                 for name, module in QPSOLVERS_BACKENDS.items())
