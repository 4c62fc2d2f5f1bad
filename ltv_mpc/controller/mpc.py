"""One agent's MPC by successive linearization: linearize -> assemble -> solve -> shift.

Each call of :meth:`MPC.solve`:

1. takes the previous plan shifted by one step (its last input replaced by the terminal feedback
   ``u_bar + K (x_N - x_bar)``) and rolls it out on the nonlinear RK4 model from the measured
   state, so the reference ``(X_ref, U_ref)`` is dynamically consistent;
2. linearizes the RK4 map along it (exact sensitivities), giving the affine LTV model
   ``x_{k+1} = A_k x_k + B_k u_k + c_k``;
3. writes the QP's values into the fixed pattern (inputs limited to a trust region
   ``|u_k - u_ref,k| <= tr`` that is inactive at a fixed point) and solves it warm-started;
4. for the ellipsoidal terminal set on a pure QP backend, adds tangent cuts and re-solves while
   the plan leaves the ellipsoid by more than ``cut_tolerance``;
5. rolls the planned inputs out on the nonlinear model and records the gap between the QP's
   linear prediction and that rollout.

The first call (or the first after :meth:`MPC.reset`) iterates steps 2-4 to convergence with a
proximal term (a cold-start SQP); later calls do one QP (real-time iteration) unless
``sqp_iterations > 1``.

The terminal constraint ``||x_N - x_bar||_P <= alpha`` carries an exact-penalty slack
``s >= 0`` with cost ``slack_weight * s``: whenever the hard problem is feasible and its
multiplier is below ``slack_weight`` the slack is zero and the constraint is exact; when the
hard problem is infeasible (a quadcopter 5 m up cannot stop at the platform within 3 s) the
solve still returns the plan that misses the set least, and the plan reports by how much.

Hard state bounds hold on the plant (:mod:`ltv_mpc.controller.bounds`): the first input is
checked on the plant's flow and corrected if the next state would leave a bound (and the QP's
state bounds can be tightened by the backend's primal tolerance, ``MPCOptions.bound_margin``). With
``MPCOptions.deviations`` the backends solve the QP in deviations from the step's reference
(``QPProblem.origin``), so that their tolerances mean the same 1 km from the origin as next to
it (off by default: see its documentation). A step whose hard QP fails, or whose
measured state already breaks a state bound, is solved by the soft QP
(``MPCOptions.state_bounds``).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import Any, NamedTuple, cast

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc.controller.bounds import FirstStep
from ltv_mpc.controller.coldstart import ConicColdStart
from ltv_mpc.controller.options import TERMINAL_MODES, MPCOptions, options_from
from ltv_mpc.controller.plan import Plan, PlanArrays, TerminalReport, paper_cost
from ltv_mpc.controller.terminal import StepData, Terminal, make_terminal
from ltv_mpc.discretize import rollout
from ltv_mpc.errors import ConfigError, DimensionError, bad_value
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.qp.assemble import QPProblem
from ltv_mpc.qp.fused import (
    PlanNumbers,
    StepWriter,
    all_finite,
    shift_inputs_into,
    tangent_cut_into,
    terminal_check,
)
from ltv_mpc.qp.layout import IntArray, build_layout
from ltv_mpc.solvers.base import Backend, SolveResult, SolveStatus
from ltv_mpc.solvers.budget import BudgetedBackend
from ltv_mpc.solvers.registry import DEFAULT_SOLVER, backend_info, make_backend
from ltv_mpc.validation import (
    horizon_steps,
    matrix,
    positive,
    real_array,
    vector,
    weight_matrix,
)
from terminal_sets import TerminalIngredients, compute_terminal_ingredients, stabilizability

logger = logging.getLogger("ltv_mpc.controller")

#: Largest terminal radius accepted (its square must stay a finite float).
ALPHA_MAX = 1e100

#: Statuses of the hard QP after which a step tries the soft QP (``state_bounds="recover"``):
#: those a state bound out of reach gives; a numerical failure is a fallback as before.
SOFT_RETRY = frozenset({SolveStatus.PRIMAL_INFEASIBLE, SolveStatus.MAX_ITERATIONS})

#: The free side of a state-box row added for an override (see MPC._state_box_override).
_FREE_BOUND = 1e6


def _no_margin(scale: float) -> float:
    """No tightening (``MPCOptions.bound_margin = False``)."""
    return 0.0


@dataclass
class _Memory:
    """What the controller remembers between calls (the cuts live in its terminal)."""

    inputs: FloatArray | None = None
    nominal_terminal: FloatArray | None = None
    y: FloatArray | None = None
    fallbacks: int = 0
    slack: float = 0.0


def _box(name: str, value: ArrayLike, size: int) -> FloatArray:
    """A state-bound override: shape (size,), NaN or a real number (infinite allowed)."""
    arr = real_array(name, value)
    if arr.shape != (size,):
        raise DimensionError(f"{name}: got shape {arr.shape}, expected ({size},)")
    return arr


class _BoxedModel:
    """The model as the QP pattern sees it, with box rows also for ``extra`` state components
    (their bounds stay the model's, infinite, until :meth:`MPC.solve` overrides them)."""

    def __init__(self, model: Model, extra: frozenset[int]) -> None:
        self._model, self._extra = model, sorted(extra)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._model, name)

    @property
    def x_lower(self) -> FloatArray:
        lo = self._model.x_lower.copy()
        lo[self._extra] = np.where(np.isfinite(lo[self._extra]), lo[self._extra], -1e300)
        return lo


class Target(NamedTuple):
    """The rendezvous point of one step: ``theta`` (3,), ``x_bar = H_x theta`` (nx,),
    ``u_bar = H_u theta`` (nu,) and the terminal radius ``alpha`` (P-norm)."""

    theta: FloatArray
    x_bar: FloatArray
    u_bar: FloatArray
    alpha: float


class SQPRun(NamedTuple):
    """The linearizations of one step: the last solve's ``result``, the unpacked plan of the
    last usable solve (``None`` if none), the linearizations ``sqp``, and the sums over the
    QP solves: ``iterations``, ``qp_solves``, ``resolves`` (for cuts), and ``timing`` (ms)."""

    result: SolveResult
    arrays: PlanArrays | None
    sqp: int
    iterations: int
    qp_solves: int
    resolves: int
    timing: dict[str, float]


class MPC:
    """Linearized MPC of one agent, with its own QP workspace and memory.

    Parameters
    ----------
    model
        The vehicle model.
    horizon
        Prediction horizon ``T``, in seconds (a multiple of ``dt``).
    dt
        Sampling period, in seconds.
    Q, R
        Stage weights: diagonals (lengths nx, nu) or full matrices, positive definite.
    solver
        ``"osqp_ipm"`` (the default: OSQP, and an interior point of the package's own, warm,
        for a QP OSQP does not solve within 10 iterations, held while OSQP keeps leaving them),
        ``"osqp"`` (native, the paper's reproduction), ``"ipm"`` (the interior point alone, on
        the QP's fixed pattern, taking the terminal ellipsoid exactly), ``"clarabel"`` (native,
        exact cones) or any qpsolvers backend name (``"piqp"``, ``"daqp"``, ...).
    terminal
        ``"ellipsoid"`` (default), ``"polytope"`` or ``"none"``.
    terminal_weight
        Terminal weight ``P``, shape (nx, nx); default the Chen-Allgower weight of
        :func:`terminal_sets.compute_terminal_ingredients`.
    terminal_gain
        Local feedback ``K``, shape (nu, nx), used to extend the shifted plan; default from the
        same ingredients.
    alpha
        Default terminal radius (P-norm); default the ingredients' ``alpha_bar``.
    ingredients
        Precomputed :class:`terminal_sets.TerminalIngredients` (skips their computation).
    solver_settings
        Backend settings overriding its defaults and the model's tuned settings for that
        backend (``model.solver_settings[solver]``, see :func:`ltv_mpc.solvers.make_backend`).
    options
        :class:`MPCOptions`, or a mapping of its fields.

    Raises
    ------
    ConfigError
        On any bad argument (:class:`~ltv_mpc.errors.DimensionError` for a wrong shape), and
        for ``terminal="ellipsoid"`` or ``"polytope"`` when the model's linearization at rest is
        not stabilizable (no terminal ingredients exist; ``terminal="none"`` works).
    SolverNotFound
        If ``solver`` is unknown or not installed.

    Notes
    -----
    With ``terminal="none"`` on a model whose linearization is not stabilizable, the terminal
    cost is the stage weight ``Q`` and the shifted plan is extended by ``u_bar`` (``K = 0``).
    """

    def __init__(self, model: Model, *, horizon: float, dt: float, Q: ArrayLike, R: ArrayLike,
                 solver: str = DEFAULT_SOLVER, terminal: str = "ellipsoid",
                 terminal_weight: ArrayLike | None = None, terminal_gain: ArrayLike | None = None,
                 alpha: float | None = None, ingredients: TerminalIngredients | None = None,
                 solver_settings: Mapping[str, Any] | None = None,
                 options: MPCOptions | Mapping[str, Any] | None = None) -> None:
        if not isinstance(model, Model):
            raise bad_value("model", type(model).__name__, "a Quadcopter, Boat or Model")
        self.model = model
        self.N = horizon_steps(horizon, dt)
        self.dt, self.horizon = float(dt), float(horizon)
        self.Q = weight_matrix("Q", Q, model.nx)
        self.R = weight_matrix("R", R, model.nu)
        if not isinstance(terminal, str) or terminal not in TERMINAL_MODES:
            raise bad_value("terminal", terminal, f"one of {', '.join(TERMINAL_MODES)}")
        self.terminal = terminal
        self.options = options_from(options)
        self.solver = solver
        conic = backend_info(solver).conic
        self.ingredients = self._terminal_ingredients(ingredients, terminal_weight,
                                                      terminal_gain, alpha)
        self.P_terminal = (self.ingredients.P if terminal_weight is None
                           else weight_matrix("terminal_weight", terminal_weight, model.nx))
        self.K = (np.asarray(self.ingredients.K, dtype=float) if terminal_gain is None
                  else matrix("terminal_gain", terminal_gain, (model.nu, model.nx)))
        self.alpha_bar = float(self.ingredients.alpha_bar if alpha is None
                               else positive("alpha", alpha, maximum=ALPHA_MAX))
        self.terminal_constraint: Terminal = make_terminal(
            terminal, conic=conic, P=self.P_terminal, options=self.options)
        self._cold_start = self._conic_cold_start()
        self.memory = _Memory()
        self._extra_boxed: frozenset[int] = frozenset()  # see _state_box_override
        self._budget = BudgetedBackend()  # armed at the real-time steps with time_budget_ms
        self._solver_settings = solver_settings
        self._soft: MPC | None = None  # the soft QP's controller (see _soft_controller)
        backend = make_backend(solver, solver_settings, model=model)
        self._margin = backend.bound_margin if self.options.bound_margin else _no_margin
        self._build(backend)
        if self.options.state_bounds == "recover":
            # set up now, not at the real-time step whose hard QP first fails
            self._soft_controller()

    # -- construction --------------------------------------------------------------------------
    def _terminal_ingredients(self, ingredients: TerminalIngredients | None,
                              P: ArrayLike | None, K: ArrayLike | None,
                              alpha: float | None) -> TerminalIngredients:
        """The given ingredients, the user's ``(P, K, alpha)``, or computed (if they exist)."""
        if ingredients is not None:
            if not isinstance(ingredients, TerminalIngredients):
                raise bad_value("ingredients", type(ingredients).__name__,
                                "a terminal_sets.TerminalIngredients")
            return ingredients
        if P is not None and K is not None and alpha is not None:
            return TerminalIngredients(kind=self.model.kind, K=np.asarray(K, dtype=float),
                                       P=np.asarray(P, dtype=float), kappa=float("nan"),
                                       kappa_bound=float("nan"), r1=float("nan"),
                                       alpha_bar=float(alpha), binding_constraint="user")
        check = stabilizability(self.model, self.dt)
        if check.stabilizable:
            return compute_terminal_ingredients(self.model, self.Q, self.R)
        if self.terminal != "none":
            raise ConfigError(
                f"terminal={self.terminal!r}: {check.reason}, so no terminal set exists; "
                "expected terminal=\"none\" for this model")
        logger.info("%s: %s; terminal='none' runs with P = Q and K = 0", self.model.kind,
                    check.reason)
        return TerminalIngredients(kind=self.model.kind, K=np.zeros((self.model.nu,
                                                                     self.model.nx)),
                                   P=self.Q, kappa=float("nan"), kappa_bound=float("nan"),
                                   r1=float("nan"), alpha_bar=1.0,
                                   binding_constraint="none: not stabilizable")

    def _conic_cold_start(self) -> ConicColdStart | None:
        """The conic cold start, when the options (or ``"auto"`` and cutting planes) ask it."""
        choice = self.options.cold_start_solver
        if choice == "auto":
            if not self.terminal_constraint.conic_cold_start:
                return None
            choice = "clarabel"
        elif choice == self.solver:
            return None
        options = replace(self.options, cold_start_solver=choice)
        return ConicColdStart(lambda: MPC(
            self.model, horizon=self.horizon, dt=self.dt, Q=self.Q, R=self.R, solver=choice,
            terminal=self.terminal, terminal_weight=self.P_terminal, terminal_gain=self.K,
            alpha=self.alpha_bar, ingredients=self.ingredients, options=options))

    def _build(self, backend: Backend) -> None:
        """The fixed QP pattern, its first values, the backend's set-up and every kernel."""
        opts, m, term = self.options, self.model, self.terminal_constraint
        pattern = cast(Model, _BoxedModel(m, self._extra_boxed))  # see _state_box_override
        self.layout = build_layout(pattern, N=self.N, Q=self.Q, R=self.R, terminal_rows=term.rows,
                                   n_term=term.n_rows, polytope_facets=opts.polytope_facets,
                                   variant="conic" if backend_info(self.solver).conic else "qp",
                                   soft_states=opts.state_bounds == "soft")
        prob = self.problem = QPProblem.empty(self.layout)
        prob.set_state_slacks(opts.state_slack_weight)  # (none in the hard QP)
        term.bind(self.layout, prob)
        self._first_step = FirstStep(m, self.layout.xbox_index, self.dt, self._margin)
        self._written_boxes: tuple[bytes, bytes] | None = None
        self._write_state_boxes(m.x_lower, m.x_upper)
        prob.set_norm_polygons(self._margin)
        prob.set_slack_bounds(np.inf if term.has_slack else 0.0)
        self._u_lower, self._u_upper = m.u_lower, m.u_upper
        self._trust = opts.trust_region * (m.u_upper - m.u_lower)
        self._set_weights(prob, opts.cold_start_proximal)
        self._C, self._H_x, self._H_u = m.C, m.H_x, m.H_u
        self._writer = StepWriter(m, self.layout, self.dt, self.Q, self.R, self.P_terminal)
        self._writer.z[:] = 0.0  # the entries it never writes (state-bound slacks) stay 0
        if opts.deviations:  # the backends solve in deviations from the reference
            prob.origin, prob.shifted = self._writer.z, True
        # scratch of the real-time step, reused (nothing that outlives a step points into it)
        self._U_shift = np.empty((self.N, m.nu))
        self._y_shifted = np.empty(self.layout.m)
        self._K_c = np.ascontiguousarray(self.K, dtype=float)
        x_bar, u_bar = m.steady_state(np.zeros(3))
        U0 = np.tile(u_bar, (self.N, 1))
        self._writer.linearize(x_bar, U0)
        term.write(self._writer, self._step_data(x_bar, U0, x_bar, u_bar, opts.proximal),
                   self.alpha_bar)
        term.set_up(x_bar, self.alpha_bar)
        # the values the workspace is set up with, for reset() (a conic solver equilibrates
        # its data at set-up: the same values give the same iterates as a new controller)
        cone = prob.terminal_cone
        self._pristine = (prob.q.copy(), prob.l.copy(), prob.u.copy(),
                          self.layout.P.data.copy(), self.layout.A.data.copy(),
                          None if cone is None else cone.x_bar.copy(),
                          None if cone is None else cone.alpha)
        self._pristine_origin = prob.origin.copy()
        backend.setup(prob)
        self.backend = backend
        self._compile_kernels(x_bar, u_bar, U0)
        term.after_setup(x_bar, self.alpha_bar)
        # whatever the build's writes left in the memory (a cut, were the steady state's rollout
        # off x_bar), a new controller starts from nothing, exactly like a reset one
        self.forget()

    def _compile_kernels(self, x_bar: FloatArray, u_bar: FloatArray, U0: FloatArray) -> None:
        """Compile (or load) every kernel of the real-time step now, not in the first steps."""
        m, z = self.model, self._writer.z
        self._writer.read_plan(z, U0, x_bar, x_bar, u_bar)
        tangent_cut_into(np.ones(m.nx), self.P_terminal, np.empty(m.nx))
        all_finite(z)
        terminal_check(z, np.ascontiguousarray(self.layout.x_cols[-1], dtype=np.int64), x_bar,
                       np.ascontiguousarray(self.P_terminal, dtype=float), np.empty(m.nx))
        shift_inputs_into(U0, x_bar, x_bar, u_bar, self._K_c, self._u_lower, self._u_upper,
                          self._U_shift)

    def _set_weights(self, prob: QPProblem, proximal: float) -> None:
        prob.set_weights(Q=self.Q, R=self.R, P_terminal=self.P_terminal, dt=self.dt,
                         proximal=proximal, slack_quadratic=1.0)
        self._current_prox = proximal

    def _step_data(self, x0: FloatArray, U_ref: FloatArray, x_bar: FloatArray,
                   u_bar: FloatArray, proximal: float) -> StepData:
        return StepData(x0=x0, U_ref=U_ref, x_bar=x_bar, u_bar=u_bar, proximal=proximal,
                        slack_weight=self.options.slack_weight, trust=self._trust)

    # -- public API ------------------------------------------------------------------------------
    def forget(self, *, inputs: FloatArray | None = None,
               nominal_terminal: FloatArray | None = None) -> None:
        """Forget the memory (previous plan, duals, cuts) but keep the solver's workspace.

        ``inputs`` and ``nominal_terminal`` (shapes (N, nu), (nx,)) seed the next reference
        (the conic cold start hands its plan over this way).
        """
        self.memory = _Memory(inputs=inputs, nominal_terminal=nominal_terminal)
        self.terminal_constraint.forget()

    def reset(self) -> None:
        """Forget the previous plan, the duals and the cuts (the next solve cold-starts).

        The solver's workspace is set up again too: OSQP adapts its step size ``rho`` from
        solve to solve, and a workspace that kept it would make the next run differ from a new
        controller's. After ``reset()`` the controller gives the same plans as a new one.
        """
        self.forget()
        prob = self.problem
        q, lo, hi, P_x, A_x, cone_x_bar, cone_alpha = self._pristine
        prob.q[:], prob.l[:], prob.u[:] = q, lo, hi
        self.layout.P.data[:], self.layout.A.data[:] = P_x, A_x
        prob.origin[:] = self._pristine_origin
        self._written_boxes = None  # the model's bounds, as the pristine rows hold them
        self._write_state_boxes(self.model.x_lower, self.model.x_upper)
        if prob.terminal_cone is not None:
            assert cone_x_bar is not None and cone_alpha is not None
            prob.terminal_cone.x_bar, prob.terminal_cone.alpha = cone_x_bar.copy(), cone_alpha
        self.backend.setup(prob)
        self._current_prox = self.options.cold_start_proximal
        if self._cold_start is not None:
            self._cold_start.reset()
        if self._soft is not None:
            self._soft.reset()

    def solve(self, x0: ArrayLike, theta: ArrayLike, *, alpha: float | None = None,
              x_lower: ArrayLike | None = None, x_upper: ArrayLike | None = None) -> Plan:
        """Solve the OCP at the measured state ``x0`` for the rendezvous point ``theta``.

        linearize -> assemble -> terminal rows -> backend -> :class:`Plan`, once at a real-time
        step (``sqp_iterations``), to convergence at a cold start.

        Parameters
        ----------
        x0
            Measured state, shape (nx,).
        theta
            Rendezvous point in output space, shape (3,), in metres; it must be an output the
            model can hold at rest (``C H_x theta = theta``: a boat's theta has height 0).
        alpha
            Terminal radius for this step (P-norm); default :attr:`alpha_bar`.
        x_lower, x_upper
            This step's state bounds for stages 1..N, shape (nx,), in the states' units; NaN
            (or ``None`` for the whole vector) keeps the model's bound. Held like the model's
            bounds: a measured state beyond one, or a hard QP they make infeasible, gives the
            soft QP's plan (``MPCOptions.state_bounds``).

        Returns
        -------
        Plan
            Never raises on a failed QP: a failure gives ``plan.fallback = True``.

        Raises
        ------
        ConfigError
            On a bad ``x0``, ``theta`` or ``alpha``.
        """
        t_start = time.perf_counter()
        x0 = vector("x0", x0, self.model.nx)
        target = self._target(theta, alpha)
        self._state_box_override(x_lower, x_upper)
        recover = self.options.state_bounds == "recover"
        if recover and self._first_step.outside(x0, self._step_box):
            plan = self._soft_step(x0, target, x_lower, x_upper, t_start)
            if plan is not None:
                return plan
        cold = self.memory.inputs is None
        if not cold and self._cold_start is not None and self._out_of_reach(target.alpha):
            return self._cold_start.step(self, x0, target.theta, target.alpha, t_start)
        deadline = self._deadline(t_start, cold)
        seed = self._cold_start.seed(x0, target.theta, target.alpha) if (
            cold and self._cold_start is not None) else None
        if seed is not None and not seed.fallback:
            self.memory.inputs, cold = seed.inputs, False
            self.memory.nominal_terminal = seed.nominal_states[-1]
        U_ref = (self._shifted_inputs(target, out=self._U_shift) if seed is None
                 else seed.inputs)
        run = self._iterate(x0, target, U_ref, cold, deadline)
        run.timing["cold_start"] = 0.0 if seed is None else seed.timing["total"]
        if recover and run.result.status in SOFT_RETRY:
            plan = self._soft_step(x0, target, x_lower, x_upper, t_start, run.timing)
            if plan is not None:
                return plan
        return self._plan(x0, target, run, t_start)

    # -- the soft QP ---------------------------------------------------------------------------
    def _soft_step(self, x0: FloatArray, target: Target, x_lower: ArrayLike | None,
                   x_upper: ArrayLike | None, t_start: float,
                   spent: Mapping[str, float] | None = None) -> Plan | None:
        """The step solved by the soft QP, its plan remembered as this controller's own;
        ``None`` if the soft QP fails too (the caller then falls back as before).

        ``spent`` is the timing of the hard attempt, added to the plan's. With a
        ``time_budget_ms``, the soft controller gets what is left of this step's budget.
        """
        soft = self._soft_controller()
        mem = self.memory
        budget = self.options.time_budget_ms
        if budget is not None and mem.inputs is not None:  # a real-time step: the time left
            left = budget - 1e3 * (time.perf_counter() - t_start)
            if left <= 0.0:
                return None
            soft.options = replace(soft.options, time_budget_ms=left)
        soft.forget(inputs=mem.inputs, nominal_terminal=mem.nominal_terminal)
        plan = soft.solve(x0, target.theta, alpha=target.alpha, x_lower=x_lower,
                          x_upper=x_upper)
        if plan.fallback:
            return None
        mem.inputs, mem.nominal_terminal = plan.inputs, plan.nominal_states[-1]
        mem.slack, mem.y, mem.fallbacks = plan.terminal.slack, None, 0
        for key, value in (spent or {}).items():
            if key in plan.timing:
                plan.timing[key] += value
        plan.timing["total"] = 1e3 * (time.perf_counter() - t_start)
        return plan

    def _soft_controller(self) -> MPC:
        """The controller of the soft QP (same model, weights, backend and settings), set up
        once and kept: with ``state_bounds="recover"`` at construction, so that the step whose
        hard QP fails does not pay for it."""
        if self._soft is None:
            self._soft = MPC(self.model, horizon=self.horizon, dt=self.dt, Q=self.Q, R=self.R,
                             solver=self.solver, terminal=self.terminal,
                             terminal_weight=self.P_terminal, terminal_gain=self.K,
                             alpha=self.alpha_bar, ingredients=self.ingredients,
                             solver_settings=self._solver_settings,
                             options=replace(self.options, state_bounds="soft"))
        return self._soft

    # -- state-box overrides (minimal hard form; to be replaced by the softened version) -----
    def _state_box_override(self, x_lower: ArrayLike | None, x_upper: ArrayLike | None) -> None:
        """Write this step's state bounds into the QP's state-box rows of stages 1..N.

        A finite override of a component the model leaves unbounded needs rows the pattern
        does not have: the pattern is built again once with rows for it (infinite bounds
        whenever it is not overridden), then kept. The soft QP's controller gets its rows at
        the same step, so that the later step whose hard QP fails does not build them.
        """
        if x_lower is None and x_upper is None and not self._extra_boxed:
            return
        m = self.model
        lo = m.x_lower.copy() if x_lower is None else _box("x_lower", x_lower, m.nx)
        hi = m.x_upper.copy() if x_upper is None else _box("x_upper", x_upper, m.nx)
        lo = np.where(np.isnan(lo), m.x_lower, lo)
        hi = np.where(np.isnan(hi), m.x_upper, hi)
        if np.any(lo > hi):
            raise bad_value("x_lower", lo.tolist(), "bounds at most x_upper")
        added = self._box_rows(np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)))
        if added and self._soft is not None:
            self._soft._box_rows(np.asarray(sorted(self._extra_boxed), dtype=np.int64))
        self._write_state_boxes(lo, hi)

    def _box_rows(self, states: IntArray) -> bool:
        """State-box rows for ``states`` (indices into x): the pattern is built again, keeping
        the memory, if some of them have none. Returns whether it was."""
        need = {int(i) for i in states} - set(self.layout.xbox_index.tolist())
        if need:
            inputs, nominal = self.memory.inputs, self.memory.nominal_terminal
            self._extra_boxed = self._extra_boxed | need
            self._build(self.backend)
            self.forget(inputs=inputs, nominal_terminal=nominal)
        return bool(need)

    def _write_state_boxes(self, lo: FloatArray, hi: FloatArray) -> None:
        """The state-box rows of stages 1..N; the added rows' free sides at +-_FREE_BOUND (a
        conic backend keeps only the rows with finite sides it was set up with)."""
        key = (lo.tobytes(), hi.tobytes())
        if key == self._written_boxes:
            return  # the same bounds as the last step's (a guard's floor): already written
        self._written_boxes = key
        extra = sorted(self._extra_boxed)
        lo, hi = lo.copy(), hi.copy()
        lay, prob = self.layout, self.problem
        self._step_box = (lo[lay.xbox_index], hi[lay.xbox_index])
        lo, hi = self._first_step.aim(lo, hi)  # tightened by the backend's tolerance
        self._step_aim = (lo[lay.xbox_index], hi[lay.xbox_index])
        lo[extra] = np.maximum(lo[extra], -_FREE_BOUND)
        hi[extra] = np.minimum(hi[extra], _FREE_BOUND)
        prob.l[lay.rows_xbox] = lo[lay.xbox_index][None, :]
        prob.u[lay.rows_xbox] = hi[lay.xbox_index][None, :]

    # -- the steps of solve --------------------------------------------------------------------
    def _target(self, theta: ArrayLike, alpha: float | None) -> Target:
        """Validated theta, its steady state and the step's radius."""
        theta_arr = vector("theta", theta, 3)
        held = self._C @ (self._H_x @ theta_arr)
        if not np.all(np.abs(held - theta_arr) <= 1e-9 * (1.0 + np.abs(theta_arr))):
            raise bad_value("theta", theta_arr.tolist(),
                            f"a point the {self.model.kind} can hold at rest: "
                            f"{np.round(held, 9).tolist()}")
        alpha_k = (self.alpha_bar if alpha is None
                   else positive("alpha", alpha, maximum=ALPHA_MAX))
        return Target(theta=theta_arr, x_bar=self._H_x @ theta_arr, u_bar=self._H_u @ theta_arr,
                      alpha=alpha_k)

    def _out_of_reach(self, alpha: float) -> bool:
        """Whether this real-time step goes to the conic delegate (slack of the last plan)."""
        return (self.options.delegate_out_of_reach
                and self.memory.slack > self.options.cut_tolerance * alpha)

    def _deadline(self, t_start: float, cold: bool) -> float | None:
        """The step's deadline (a ``perf_counter`` reading, s): ``None`` without a budget and
        at a cold start, whose solves then run without a time limit."""
        budget = self.options.time_budget_ms
        if budget is None:
            return None
        if cold:
            self._budget.release(self.backend)
            return None
        return t_start + 1e-3 * budget

    def _iterate(self, x0: FloatArray, target: Target, U_ref: FloatArray, cold: bool,
                 deadline: float | None = None) -> SQPRun:
        """SQP: linearize, assemble, solve (with the terminal's re-solves), read the plan; the
        solves share the step's ``deadline`` (see :class:`BudgetedBackend`) if there is one."""
        opts, writer, term = self.options, self._writer, self.terminal_constraint
        backend = self.backend if deadline is None else self._budget.arm(self.backend, deadline)
        max_sqp = opts.cold_start_iterations if cold else opts.sqp_iterations
        proximal = opts.cold_start_proximal if cold else opts.proximal
        max_resolves = opts.cold_start_cut_resolves if cold else opts.max_cut_resolves
        timing = {"linearize": 0.0, "assemble": 0.0, "solve": 0.0, "in_solver": 0.0,
                  "predict": 0.0}
        iterations = qp_solves = resolves = sqp = 0
        arrays: PlanArrays | None = None
        for sqp in range(1, max_sqp + 1):
            t0 = time.perf_counter()
            writer.linearize(x0, U_ref)
            t1 = time.perf_counter()
            if proximal != self._current_prox:
                self._set_weights(self.problem, proximal)
            term.write(writer, self._step_data(x0, U_ref, target.x_bar, target.u_bar, proximal),
                       target.alpha)
            if self.layout.soft_cols.size:
                self.problem.q[self.layout.soft_cols] = self._state_slack_weight(target)
            t2 = time.perf_counter()
            backend.update(self.problem)
            self._warm_start()
            solves = term.solve(backend, target.x_bar, target.alpha, max_resolves)
            t3 = time.perf_counter()
            timing["linearize"] += 1e3 * (t1 - t0)
            timing["assemble"] += 1e3 * (t2 - t1)
            timing["solve"] += 1e3 * (t3 - t2)
            timing["in_solver"] += solves.solver_ms
            iterations += solves.iterations
            qp_solves += solves.solves
            resolves += solves.resolves
            result = solves.result
            if not result.status.usable:
                break
            assert result.x is not None
            # the plan, its inputs projected on U (solver tolerances may leave one a hair
            # outside), their nonlinear rollout, the gap, the cost and the terminal distances
            arrays = PlanArrays.from_read(writer.read_plan(result.x, U_ref, x0, target.x_bar,
                                                           target.u_bar))
            U_ref = arrays.inputs
            if not cold and sqp >= max_sqp:
                break
            if (cold and arrays.numbers.step < opts.cold_start_tolerance
                    and arrays.numbers.gap < opts.gap_tolerance):
                break
        return SQPRun(result=result, arrays=arrays, sqp=sqp, iterations=iterations,
                      qp_solves=qp_solves, resolves=resolves, timing=timing)

    def _plan(self, x0: FloatArray, target: Target, run: SQPRun, t_start: float) -> Plan:
        """The step's :class:`Plan` (the fallback on a failed solve), remembered for the next."""
        t4 = time.perf_counter()
        fallback = not run.result.status.usable or run.arrays is None
        warm_start_reset = False
        if fallback or run.arrays is None:
            arrays, warm_start_reset = self._fallback(x0, target)
        else:
            arrays = run.arrays
            self.memory.fallbacks = 0
            self.memory.y = run.result.y
        arrays = self._first_step_inside(x0, arrays)
        numbers = arrays.numbers
        slack = max(numbers.slack, 0.0)
        self.memory.inputs = arrays.inputs
        self.memory.nominal_terminal = arrays.nominal_states[-1]
        self.memory.slack = slack
        term = self.terminal_constraint
        report = TerminalReport(
            mode=self.terminal, alpha=target.alpha, distance=numbers.distance,
            nominal_distance=numbers.nominal_distance,
            hard_satisfied=term.satisfied(numbers.distance, target.alpha),
            miss=max(0.0, numbers.distance - target.alpha), slack=slack,
            cuts=term.active_cuts(), resolves=run.resolves)
        t5 = time.perf_counter()
        timing = run.timing
        timing["predict"] = 1e3 * (t5 - t4)
        timing["total"] = 1e3 * (t5 - t_start)
        return Plan(states=arrays.states, inputs=arrays.inputs, outputs=arrays.outputs,
                    nominal_states=arrays.nominal_states,
                    nominal_outputs=arrays.nominal_outputs, status=run.result.status,
                    iterations=run.iterations, qp_solves=run.qp_solves,
                    sqp_iterations=run.sqp, timing=timing, prediction_gap=numbers.gap,
                    terminal=report, fallback=fallback, warm_start_reset=warm_start_reset,
                    solver=self.solver, cost=numbers.cost, theta=target.theta,
                    x_bar=target.x_bar, u_bar=target.u_bar, soft=bool(self.layout.soft_cols.size),
                    state_slack=self._state_slack(run, fallback))

    def _state_slack_weight(self, target: Target) -> float:
        """The soft QP's weight of its state-bound slacks at this step.

        The penalty is exact where the weight exceeds every state row's multiplier, and those
        grow with the distance from the target (the stage cost's gradient does). The weight is
        ``state_slack_weight`` or, if larger, ``2 T`` times the sum over the stages of the
        largest entry of the cost's gradient at the reference: an estimate of the most a unit
        of slack at one stage can save of the cost downstream (``T`` the horizon, in seconds).
        """
        writer, N = self._writer, self.N
        X = writer.X_ref
        gradient = 2.0 * self.dt * np.abs((X[:N] - target.x_bar) @ self.Q).max(axis=1).sum()
        gradient += 2.0 * float(np.abs(self.P_terminal @ (X[N] - target.x_bar)).max())
        return max(self.options.state_slack_weight, 2.0 * self.horizon * float(gradient))

    def _state_slack(self, run: SQPRun, fallback: bool) -> float:
        """The largest state-bound slack of the solution (0 in the hard QP or a fallback)."""
        cols = self.layout.soft_cols
        if fallback or not cols.size or run.result.x is None:
            return 0.0
        return max(float(np.max(run.result.x[cols])), 0.0)

    def _first_step_inside(self, x0: FloatArray, arrays: PlanArrays) -> PlanArrays:
        """The plan with its first input corrected so that the plant's next state meets the
        step's state bounds (:class:`~ltv_mpc.controller.bounds.FirstStep`), the nominal
        rollout recomputed; the plan itself when it needs no correction."""
        u0 = self._first_step.correct(x0, arrays.inputs[0], arrays.nominal_states[1],
                                      self._step_box, self._step_aim)
        if u0 is None:
            return arrays
        inputs = arrays.inputs.copy()
        inputs[0] = u0
        X_nom = rollout(self.model, x0, inputs, self.dt)
        return arrays._replace(inputs=inputs, nominal_states=X_nom,
                               nominal_outputs=X_nom @ self._C.T)

    def _fallback(self, x0: FloatArray, target: Target) -> tuple[PlanArrays, bool]:
        """The candidate of the feasibility proof (shifted plan plus terminal feedback), rolled
        out; and whether this was the ``max_fallbacks``-th in a row (warm start forgotten)."""
        U_plan = self._shifted_inputs(target)
        self.memory.fallbacks += 1
        warm_start_reset = self.memory.fallbacks >= self.options.max_fallbacks
        if warm_start_reset:
            logger.warning("%s: %d consecutive fallbacks, warm start reset", self.model.kind,
                           self.memory.fallbacks)
            self.forget(inputs=self.memory.inputs)  # duals, primal and cuts forgotten
        X_nom = rollout(self.model, x0, U_plan, self.dt)
        Y_nom = X_nom @ self._C.T
        dN = X_nom[-1] - target.x_bar
        distance = float(np.sqrt(max(dN @ self.P_terminal @ dN, 0.0)))
        cost = paper_cost(X_nom, U_plan, target.x_bar, target.u_bar, self.Q, self.R,
                          self.P_terminal, self.dt)
        numbers = PlanNumbers(gap=0.0, cost=cost, distance=distance, nominal_distance=distance,
                              step=0.0, slack=0.0)
        return PlanArrays(states=X_nom, inputs=U_plan, nominal_states=X_nom, outputs=Y_nom,
                          nominal_outputs=Y_nom, numbers=numbers), warm_start_reset

    def _shifted_inputs(self, target: Target, out: FloatArray | None = None) -> FloatArray:
        """Previous inputs shifted by one step, the terminal feedback appended, clipped to U.

        Into ``out`` (N, nu) if given (the real-time step's scratch), else a new array.
        """
        mem = self.memory
        if mem.inputs is None:
            return np.tile(target.u_bar, (self.N, 1))
        assert mem.nominal_terminal is not None
        U = np.empty((self.N, self.model.nu)) if out is None else out
        shift_inputs_into(mem.inputs, mem.nominal_terminal, target.x_bar, target.u_bar,
                          self._K_c, self._u_lower, self._u_upper, U)
        return U

    def _warm_start(self) -> None:
        """Primal: the reference (slack 0) from the writer; duals: the previous ones, shifted."""
        if not self.backend.warm_startable:
            return
        y_prev = self.memory.y
        # mode="clip" writes straight into the buffer (the indices are valid by construction)
        y = None if y_prev is None else np.take(y_prev, self.layout.y_shift,
                                                out=self._y_shifted, mode="clip")
        # consume the fresh cut slots also without duals: left over, they would zero valid duals
        self.backend.warm_start(self._writer.z, self.terminal_constraint.fresh_duals(y))
