"""Native OSQP backend: set up once, ``update`` values, warm start, solve.

OSQP sees the QP in ``dz = z - problem.origin`` (:meth:`QPProblem.deviation_vectors`): its
stopping criterion ``||A z - proj(A z)|| <= eps_abs + eps_rel max(||A z||, ||proj(A z)||)``
is relative to the largest row value, which in absolute coordinates grows with the distance
from the origin (a quadcopter 1 km up), and in deviations from the step's reference does not.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np
import osqp

from ltv_mpc.errors import ConfigError, abbreviated, bad_value
from ltv_mpc.models.base import FloatArray
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.qp.fused import clip_bounds_into
from ltv_mpc.solvers.base import BackendInfo, SolveResult, SolveStatus, checked

#: Settings tuned on the closed loop of the paper's nominal case (see README, "OSQP settings").
DEFAULT_SETTINGS: dict[str, Any] = {
    "eps_abs": 1e-4,
    "eps_rel": 1e-3,
    "eps_prim_inf": 1e-5,
    "eps_dual_inf": 1e-5,
    "max_iter": 4000,
    "polishing": False,
    "adaptive_rho": True,
    "adaptive_rho_interval": 10,
    "check_termination": 2,
    "scaling": 1,
    "warm_starting": True,
    "verbose": False,
}



def osqp_setting_names() -> frozenset[str]:
    """The settings OSQP's ``setup`` takes (the fields of its settings object)."""
    try:
        fields = osqp.OSQP().ext.OSQPSettings()
    except (AttributeError, TypeError):  # another OSQP build: no list, its own error stands
        return frozenset()
    return frozenset(name for name in dir(fields) if not name.startswith("_"))


#: OSQP's default ``time_limit``, in seconds (its "no limit").
OSQP_NO_TIME_LIMIT = 1e10

#: OSQP's infinity: bounds beyond it are clipped to it, as ``osqp.OSQP.update`` does.
OSQP_INFTY = 1e30

_STATUS = {
    "solved": SolveStatus.SOLVED,
    "solved inaccurate": SolveStatus.SOLVED_INACCURATE,
    "maximum iterations reached": SolveStatus.MAX_ITERATIONS,
    "primal infeasible": SolveStatus.PRIMAL_INFEASIBLE,
    "primal infeasible inaccurate": SolveStatus.PRIMAL_INFEASIBLE,
    "dual infeasible": SolveStatus.DUAL_INFEASIBLE,
    "dual infeasible inaccurate": SolveStatus.DUAL_INFEASIBLE,
    "problem non convex": SolveStatus.NUMERICAL_ERROR,
    "run time limit reached": SolveStatus.TIME_LIMIT,
    "interrupted": SolveStatus.FAILED,
    "unsolved": SolveStatus.FAILED,
}


class OsqpBackend:
    """OSQP through its native Python API, one persistent workspace per agent.

    Parameters
    ----------
    settings
        OSQP settings overriding :data:`DEFAULT_SETTINGS`.
    fresh_every_step
        If true, a new workspace is set up at every solve (the naive path used as the in-run
        reference of the benchmark); otherwise set up once and updated.
    """

    conic = False
    warm_startable = True

    def __init__(self, name: str, settings: Mapping[str, Any], *,
                 fresh_every_step: bool = False) -> None:
        self.name = name
        self.settings = {**DEFAULT_SETTINGS, **settings}
        self.fresh_every_step = fresh_every_step
        self._solver: osqp.OSQP | None = None
        self._ext: Any = None
        self._problem: QPProblem | None = None
        self._l = np.zeros(0)
        self._u = np.zeros(0)
        self._q = np.zeros(0)
        self._scratch = np.zeros(0)
        self._origin = np.zeros(0)
        self._dx = np.zeros(0)
        self._q_sent = np.zeros(0)
        self._shifted = False
        self._update_error = ""
        self._time_limit: float | None = None

    def setup(self, problem: QPProblem) -> None:
        """Create the workspace from the current values of ``problem``."""
        self._problem = problem
        self._l = np.empty_like(problem.l)
        self._u = np.empty_like(problem.u)
        self._q = np.empty_like(problem.q)
        self._scratch = np.empty_like(problem.l)
        self._origin = np.empty_like(problem.q)
        self._dx = np.empty_like(problem.q)
        self._origin[:] = 0.0
        self._q_sent = self._shift(problem)
        self._solver = self._new_solver(problem)
        self._ext = None if self.fresh_every_step else _extension_solver(self._solver)
        self._update_error = ""
        self._time_limit = None
        problem.P_changed = problem.A_changed = False

    def _shift(self, problem: QPProblem) -> FloatArray:
        """The bounds clipped to OSQP's infinity into ``_l``, ``_u``; returns the cost vector.

        With ``problem.shifted``, all three in deviations from ``problem.origin`` (kept for
        the solution).
        """
        self._shifted = problem.shifted
        if not problem.shifted:
            clip_bounds_into(problem.l, problem.u, OSQP_INFTY, self._l, self._u)
            return problem.q
        self._origin[:] = problem.origin
        problem.deviation_vectors(OSQP_INFTY, self._q, self._l, self._u, self._scratch)
        return self._q

    def _new_solver(self, problem: QPProblem) -> osqp.OSQP:
        """A workspace set up from the shifted vectors of the last :meth:`_shift`."""
        solver = osqp.OSQP()
        try:
            solver.setup(P=problem.layout.P, q=self._q_sent, A=problem.layout.A, l=self._l,
                         u=self._u, **self.settings)
        except Exception as exc:
            raise self._settings_error(problem, exc) from exc
        return solver

    #: This backend's setting keys besides OSQP's (listed with OSQP's in the error on an
    #: unknown key).
    own_keys: tuple[str, ...] = ()

    def _settings_error(self, problem: QPProblem, exc: Exception) -> ConfigError:
        """A one-line error naming the first setting OSQP rejects on its own (over defaults):
        an unknown key with the keys there are."""
        known = osqp_setting_names()
        unknown = [key for key in self.settings if known and key not in known]
        if unknown:
            return bad_value("solver_settings key", unknown[0],
                             f"one of {', '.join(sorted(known | set(self.own_keys)))}")
        if self.settings != DEFAULT_SETTINGS and _setup_fails(problem, DEFAULT_SETTINGS):
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            return ConfigError(f"QP data: OSQP rejected them ({abbreviated(first)})")
        for key, value in self.settings.items():
            if key in DEFAULT_SETTINGS and DEFAULT_SETTINGS[key] == value:
                continue
            if _setup_fails(problem, {**DEFAULT_SETTINGS, key: value}):
                return bad_value(f"solver_settings[{key!r}]", value,
                                 "a value OSQP accepts (see the OSQP settings documentation)")
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        return ConfigError(f"solver_settings: OSQP rejected them ({abbreviated(first)})")

    def update(self, problem: QPProblem) -> None:
        """Write the new values into the workspace (the pattern is fixed)."""
        self._q_sent = self._shift(problem)
        self._push(problem)

    def _push(self, problem: QPProblem) -> None:
        """Send the vectors of the last :meth:`_shift`, and the matrices ``problem`` flags as
        changed, to OSQP's workspace (clearing the flags unless OSQP rejected the data)."""
        if self.fresh_every_step:
            try:
                self._solver = self._new_solver(problem)
            except Exception as exc:  # noqa: BLE001 - settings passed setup(): bad data
                cause = exc.__cause__ or exc
                self._update_error = f"setup: {type(cause).__name__}: {cause}"
            problem.P_changed = problem.A_changed = False
            return
        assert self._solver is not None, "setup() must be called before update()"
        if self._ext is not None:
            # the same calls as osqp.OSQP.update, without its per-call copies and bookkeeping
            # OSQP rejects invalid data (l > u) with a non-zero code and keeps the old data:
            # the next solve would then return the previous QP's solution as "solved"
            code = self._ext.update_data_vec(self._q_sent, self._l, self._u)
            if code:
                self._update_error = f"update_data_vec: OSQP error code {code}"
            if problem.P_changed or problem.A_changed:
                code = self._ext.update_data_mat(
                    problem.layout.P.data if problem.P_changed else None, None,
                    problem.layout.A.data if problem.A_changed else None, None)
                if code:
                    self._update_error = f"update_data_mat: OSQP error code {code}"
            # after a rejected update send everything again next time: nothing stays stale
            problem.P_changed = problem.A_changed = bool(self._update_error)
            return
        if bool(np.any(self._l > self._u)):  # the public API drops OSQP's error code
            self._update_error = "update: some l > u (OSQP keeps the previous data)"
            problem.P_changed = problem.A_changed = True
            return
        kwargs: dict[str, FloatArray] = {"q": self._q_sent, "l": self._l, "u": self._u}
        if problem.P_changed:
            kwargs["Px"] = problem.layout.P.data
        if problem.A_changed:
            kwargs["Ax"] = problem.layout.A.data
        self._solver.update(**kwargs)
        problem.P_changed = problem.A_changed = False

    def bound_margin(self, scale: float) -> float:
        """``eps_abs + eps_rel |scale|``: the primal residual OSQP accepts on a row whose values
        are of magnitude ``scale`` (in the row's unit), with the QP in deviations."""
        return float(self.settings["eps_abs"] + self.settings["eps_rel"] * abs(scale))

    def set_time_limit(self, seconds: float | None) -> None:
        """Limit the next solve to ``seconds`` from now (OSQP's ``time_limit``); ``None``: none.

        OSQP counts against its limit the data update since the previous solve (scaling and
        refactorization included), which has already run: it is added to ``seconds``. The
        limit is checked between iterations, so a solve may overrun it by one iteration.
        """
        assert self._solver is not None, "setup() must be called before set_time_limit()"
        default = float(self.settings.get("time_limit", OSQP_NO_TIME_LIMIT))
        if seconds is None:
            if self._time_limit is None:
                return
            limit, self._time_limit = default, None
        else:
            spent = float(self._ext.info.update_time) if self._ext is not None else 0.0
            limit = self._time_limit = min(max(float(seconds), 1e-9) + spent, default)
        if self._ext is not None:
            self._solver.settings.time_limit = limit
            self._ext.update_settings(self._solver.settings)
        else:
            self._solver.update_settings(time_limit=limit)

    def warm_start(self, x: FloatArray, y: FloatArray | None) -> None:
        """Start the next solve from ``(x, y)`` (``x`` absolute, shape (n,))."""
        dx = np.subtract(x, self._origin, out=self._dx) if self._shifted else x
        if self._ext is not None:
            self._ext.warm_start(dx, y)
        elif self._solver is not None:
            if y is None:
                self._solver.warm_start(x=dx)
            else:
                self._solver.warm_start(x=dx, y=y)

    def solve(self) -> SolveResult:
        """Solve; never raises on a failed solve."""
        assert self._solver is not None, "setup() must be called before solve()"
        start = time.perf_counter()
        if self._update_error:
            # the workspace holds the previous QP: solving it would answer the wrong question
            raw, self._update_error = self._update_error, ""
            return SolveResult(status=SolveStatus.FAILED, x=None, y=None, iterations=-1,
                               solve_ms=0.0, raw_status=raw, solver_ms=0.0)
        try:
            if self._ext is not None:
                self._ext.solve()
                info = self._ext.info
                solution = self._ext.solution
                # each access returns a new array that owns its data: no copy needed
                raw, iters, x, y = str(info.status), int(info.iter), solution.x, solution.y
                run_ms = 1e3 * float(info.run_time)
            else:
                res = self._solver.solve(raise_error=False)
                raw, iters = str(res.info.status), int(res.info.iter)
                run_ms = 1e3 * float(res.info.run_time)
                x = None if res.x is None else np.array(res.x)
                y = None if res.y is None else np.array(res.y)
        except Exception as exc:  # noqa: BLE001 - any solver fault becomes a status
            return SolveResult(status=SolveStatus.FAILED, x=None, y=None, iterations=-1,
                               solve_ms=1e3 * (time.perf_counter() - start),
                               raw_status=f"exception: {exc}")
        if x is not None and self._shifted:
            x += self._origin  # back to absolute coordinates
        elapsed = 1e3 * (time.perf_counter() - start)
        status = _STATUS.get(raw.lower(), SolveStatus.FAILED)
        return SolveResult(status=checked(status, x), x=x, y=y, iterations=iters,
                           solve_ms=elapsed, raw_status=raw, solver_ms=run_ms)


def _setup_fails(problem: QPProblem, settings: Mapping[str, Any]) -> bool:
    """Whether OSQP refuses to set up ``problem`` with ``settings``."""
    try:
        osqp.OSQP().setup(P=problem.layout.P, q=problem.q, A=problem.layout.A, l=problem.l,
                          u=problem.u, **settings)
    except Exception:  # noqa: BLE001 - any refusal counts
        return True
    return False


def _extension_solver(solver: osqp.OSQP) -> Any:
    """The compiled solver behind ``osqp.OSQP`` (osqp >= 1.0), or ``None`` if not recognised.

    ``osqp.OSQP.update`` and ``solve`` copy the bound vectors and build result namespaces at
    every call (about 25 us per step here); the backend calls the same extension methods
    directly when they are there and falls back to the public API otherwise.
    """
    ext = getattr(solver, "_solver", None)
    needed = ("update_data_vec", "update_data_mat", "warm_start", "solve", "solution", "info")
    if ext is None or not all(hasattr(ext, name) for name in needed):
        return None
    return ext


def backend_infos() -> tuple[BackendInfo, ...]:
    """``osqp`` and the benchmark's ``osqp_fresh`` (a new workspace every step)."""
    return (BackendInfo(name="osqp", factory=lambda n, s: OsqpBackend(n, s), module="osqp",
                        extra="osqp", conic=False),
            BackendInfo(name="osqp_fresh",
                        factory=lambda n, s: OsqpBackend(n, s, fresh_every_step=True),
                        module="osqp", extra="osqp", conic=False))
