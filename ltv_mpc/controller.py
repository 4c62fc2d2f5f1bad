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
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc.discretize import rollout
from ltv_mpc.errors import ConfigError, DimensionError, bad_value, check_fields
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.qp.assemble import QPProblem, TerminalCone
from ltv_mpc.qp.fused import (
    PlanNumbers,
    StepWriter,
    all_finite,
    shift_inputs_into,
    tangent_cut_into,
    terminal_check,
    write_cut_rows,
)
from ltv_mpc.qp.layout import build_layout
from ltv_mpc.solvers.base import Backend, SolveResult, SolveStatus, backend_info, make_backend

logger = logging.getLogger(__name__)

TERMINAL_MODES = ("ellipsoid", "polytope", "none")


@dataclass(frozen=True, kw_only=True)
class TerminalReport:
    """How the plan met the terminal constraint.

    Attributes
    ----------
    mode
        ``"ellipsoid"``, ``"polytope"`` or ``"none"``.
    alpha
        Radius used at this step (P-norm).
    distance
        ``||x_N - x_bar||_P`` of the QP plan.
    nominal_distance
        ``||x_hat_N - x_bar||_P`` of the nonlinear rollout of the planned inputs.
    hard_satisfied
        Whether the QP plan meets the hard constraint (within ``cut_tolerance`` of alpha for
        cutting planes); always true for ``"none"``.
    miss
        ``max(0, distance - alpha)``: how far the plan is outside the set.
    slack
        Value of the exact-penalty slack.
    cuts
        Cutting planes active in the QP at the last solve (``"ellipsoid"`` on QP backends).
    resolves
        Extra warm-started solves spent on cuts at this step.
    """

    mode: str
    alpha: float
    distance: float
    nominal_distance: float
    hard_satisfied: bool
    miss: float
    slack: float
    cuts: int
    resolves: int


@dataclass(frozen=True, kw_only=True)
class Plan:
    """The result of one MPC step.

    Attributes
    ----------
    states
        QP prediction ``x_0 .. x_N``, shape (N + 1, nx).
    inputs
        Planned inputs ``u_0 .. u_{N-1}``, shape (N, nu) (the fallback inputs on a fallback).
    outputs
        ``C x`` of :attr:`states`, shape (N + 1, 3).
    nominal_states
        Nonlinear RK4 rollout of :attr:`inputs` from ``x_0`` (the paper's nominal trajectory,
        eq. 2), shape (N + 1, nx).
    nominal_outputs
        ``C x`` of :attr:`nominal_states`, shape (N + 1, 3).
    status
        Status of the last QP solve of the step.
    iterations
        Solver iterations, summed over the QP solves of the step.
    qp_solves
        QP solves in this step (SQP iterations and cut re-solves).
    sqp_iterations
        Linearizations in this step.
    timing
        Milliseconds: ``linearize`` (reference rollout and RK4 sensitivities), ``assemble``
        (writing the QP's values in place), ``solve`` (the backend's update, which for OSQP
        re-scales and refactors its KKT matrix, plus the solves), ``in_solver`` (the part of
        ``solve`` the solver's own timer counts, OSQP only, NaN for the other backends: the rest
        is the interface's and the cutting planes' Python), ``predict`` (nonlinear rollout
        of the plan), ``cold_start`` (the conic cold-start SQP that seeds a cutting-plane backend,
        0 otherwise) and ``total`` (the whole call).
    prediction_gap
        ``max_k ||C (x_k - x_hat_k)||``, in metres: how far the QP's linear prediction is from
        the nonlinear rollout of the same inputs.
    terminal
        Terminal-constraint report.
    fallback
        Whether the solve failed and the shifted previous plan was applied instead.
    warm_start_reset
        Whether this fallback was the ``max_fallbacks``-th in a row, after which the controller
        forgot its warm start (primal, duals, cuts); it also logs a warning.
    solver
        Backend that produced this plan: the chosen one, or the conic delegate (Clarabel) on a
        step where a cutting-plane backend's terminal set was out of reach (see
        ``MPCOptions.cold_start_solver``).
    cost
        The paper's cost (eq. 5, rectangle rule) of the nominal rollout, dimensionless.
    theta, x_bar, u_bar
        Rendezvous point, shape (3,), and its steady state.
    """

    states: FloatArray
    inputs: FloatArray
    outputs: FloatArray
    nominal_states: FloatArray
    nominal_outputs: FloatArray
    status: SolveStatus
    iterations: int
    qp_solves: int
    sqp_iterations: int
    timing: dict[str, float]
    prediction_gap: float
    terminal: TerminalReport
    fallback: bool
    warm_start_reset: bool
    solver: str
    cost: float
    theta: FloatArray
    x_bar: FloatArray
    u_bar: FloatArray

    @property
    def first_input(self) -> FloatArray:
        """The input to apply now, shape (nu,)."""
        return self.inputs[0]


@dataclass(frozen=True, kw_only=True)
class MPCOptions:
    """Numerical options of :class:`MPC` (all keyword-only, all with documented defaults).

    Parameters
    ----------
    trust_region
        Half-width of the input trust region as a fraction of each input's range.
    proximal
        Weight of ``||u - u_ref||^2`` at real-time steps (0: none).
    sqp_iterations
        Linearizations per real-time step.
    cold_start_iterations
        Maximum SQP iterations of the cold start.
    cold_start_proximal
        Proximal weight of the cold-start SQP.
    cold_start_tolerance
        Cold start converged when ``max |u_new - u_ref|`` over the horizon, relative to each
        input's range, is below this and the prediction gap is below ``gap_tolerance``.
    gap_tolerance
        Prediction-gap tolerance of the cold start, in metres.
    polytope_facets
        Facets of the inner polygon of each norm constraint (pure QP backends).
    terminal_facets
        Facets per coordinate pair of the terminal inner polytope (``terminal="polytope"``).
    n_cuts
        Preallocated cutting-plane rows (``terminal="ellipsoid"`` on QP backends).
    cut_tolerance
        Accepted relative violation of the ellipsoid by a cut-plane solution
        (``distance <= (alpha + s)(1 + cut_tolerance)``, ``s`` the exact-penalty slack).
    max_cut_resolves
        Extra warm-started solves per QP for cuts at a real-time step.
    cold_start_cut_resolves
        The same during the cold start (which must converge, so it may spend more).
    cold_start_solver
        Backend of the cold-start SQP. ``"auto"``: Clarabel (exact cones) when the terminal set
        is the ellipsoid and the real-time backend is a pure QP solver, whose cutting planes
        converge too slowly for a cold start far from the set; otherwise the backend itself.
        The converged cold-start plan then seeds the real-time loop of the chosen backend. The
        same delegate also takes the real-time steps while the previous plan's terminal slack
        is positive (the set out of reach) if ``delegate_out_of_reach``; ``Plan.solver`` says
        which backend produced each plan.
    delegate_out_of_reach
        Hand the real-time steps with the terminal set out of reach to the conic delegate.
        Off by default: with ``slack_weight = 50`` OSQP takes them itself in tens of iterations,
        faster than an interior-point step.
    soft_terminal
        Whether the terminal constraint has the exact-penalty slack (recommended).
    slack_weight
        Linear cost of the slack. It must exceed the terminal constraint's multiplier for the
        penalty to be exact (the slack zero whenever the set is reachable); the cut multipliers
        of the quadcopter's reachable steps peaked at 9.4 (``nominal``) and 10.1 (``wind``).
        Much larger weights make
        the out-of-reach QP nearly a linear programme in the slack, on which ADMM needs
        hundreds to thousands of iterations.
    max_fallbacks
        Consecutive fallbacks after which the warm start is forgotten.
    """

    trust_region: float = 0.25
    proximal: float = 0.0
    sqp_iterations: int = 1
    cold_start_iterations: int = 60
    cold_start_proximal: float = 0.5
    cold_start_tolerance: float = 1e-3
    gap_tolerance: float = 1e-3
    polytope_facets: int = 8
    terminal_facets: int = 8
    n_cuts: int = 12
    cut_tolerance: float = 0.01
    max_cut_resolves: int = 4
    cold_start_cut_resolves: int = 20
    cold_start_solver: str = "auto"
    soft_terminal: bool = True
    slack_weight: float = 50.0
    max_fallbacks: int = 5
    delegate_out_of_reach: bool = False

    def __post_init__(self) -> None:
        check_fields(self, ("trust_region", "slack_weight", "cold_start_tolerance",
                            "gap_tolerance", "cut_tolerance"), "positive")
        check_fields(self, ("proximal", "cold_start_proximal"), "nonnegative")
        check_fields(self, ("sqp_iterations", "cold_start_iterations", "n_cuts",
                            "max_fallbacks"), "count")
        check_fields(self, ("max_cut_resolves", "cold_start_cut_resolves"), "count0")
        for name in ("soft_terminal", "delegate_out_of_reach"):
            if not isinstance(getattr(self, name), bool):
                raise bad_value(name, getattr(self, name), "true or false")


def weight_matrix(name: str, value: ArrayLike, size: int) -> FloatArray:
    """A weight from a diagonal (length ``size``) or a full matrix, checked positive definite.

    Raises
    ------
    ConfigError
        If the shape is wrong, an entry is not finite, or the matrix is not symmetric positive
        definite.
    """
    arr = np.asarray(value, dtype=float)
    if arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise DimensionError(
            f"{name}: got shape {arr.shape}, expected ({size},) or ({size}, {size})")
    if not np.all(np.isfinite(arr)):
        raise bad_value(name, value, "finite entries")
    if not np.allclose(arr, arr.T, atol=1e-12):
        raise bad_value(name, "a non-symmetric matrix", "a symmetric matrix")
    if np.min(np.linalg.eigvalsh(arr)) <= 0:
        raise bad_value(name, np.diag(arr).tolist(), "a positive-definite weight")
    return arr


def paper_cost(X: FloatArray, U: FloatArray, x_bar: FloatArray, u_bar: FloatArray,
               Q: FloatArray, R: FloatArray, P: FloatArray, dt: float) -> float:
    """The paper's cost (eq. 5) of a trajectory, the integral by the rectangle rule.

    ``sum_k dt (||x_k - x_bar||_Q^2 + ||u_k - u_bar||_R^2) + ||x_N - x_bar||_P^2``.
    """
    dX = X[:-1] - x_bar
    dU = U - u_bar
    dN = X[-1] - x_bar
    stage = np.einsum("ki,ij,kj->", dX, Q, dX) + np.einsum("ki,ij,kj->", dU, R, dU)
    return float(dt * stage + dN @ P @ dN)


@dataclass
class _Memory:
    """What the controller remembers between calls."""

    inputs: FloatArray | None = None
    nominal_terminal: FloatArray | None = None
    y: FloatArray | None = None
    fallbacks: int = 0
    cut_G: FloatArray | None = None
    cut_count: int = 0
    fresh_slots: list[int] = field(default_factory=list)
    slack: float = 0.0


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
        ``"osqp"`` (native, default), ``"clarabel"`` (native, exact cones) or any qpsolvers
        backend name (``"piqp"``, ``"daqp"``, ...).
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
        Backend settings overriding its defaults (the backend's defaults for this vehicle: some
        backends carry settings tuned per vehicle kind, see
        :func:`ltv_mpc.solvers.vehicle_settings`).
    options
        :class:`MPCOptions`, or a mapping of its fields.
    """

    def __init__(self, model: Model, *, horizon: float, dt: float, Q: ArrayLike, R: ArrayLike,
                 solver: str = "osqp", terminal: str = "ellipsoid",
                 terminal_weight: ArrayLike | None = None, terminal_gain: ArrayLike | None = None,
                 alpha: float | None = None, ingredients: Any = None,
                 solver_settings: Mapping[str, Any] | None = None,
                 options: MPCOptions | Mapping[str, Any] | None = None) -> None:
        if not isinstance(model, Model):
            raise bad_value("model", type(model).__name__, "a Quadcopter, Boat or Model")
        self.model = model
        self.dt = _positive("dt", dt)
        horizon = _positive("horizon", horizon)
        steps = horizon / self.dt
        if abs(steps - round(steps)) > 1e-9 * max(1.0, steps) or round(steps) < 1:
            raise bad_value("horizon", horizon, f"a positive multiple of dt = {self.dt}")
        self.N = round(steps)
        self.horizon = horizon
        self.Q = weight_matrix("Q", Q, model.nx)
        self.R = weight_matrix("R", R, model.nu)
        if terminal not in TERMINAL_MODES:
            raise bad_value("terminal", terminal, f"one of {', '.join(TERMINAL_MODES)}")
        self.terminal = terminal
        if options is None:
            options = MPCOptions()
        elif isinstance(options, Mapping):
            options = _options_from_mapping(options)
        self.options = options
        info = backend_info(solver)
        self.solver = solver
        self.ingredients = self._ingredients(ingredients, terminal_weight, terminal_gain, alpha)
        self.P_terminal = (self.ingredients.P if terminal_weight is None
                           else weight_matrix("terminal_weight", terminal_weight, model.nx))
        self.K = (np.asarray(self.ingredients.K, dtype=float) if terminal_gain is None
                  else _matrix("terminal_gain", terminal_gain, (model.nu, model.nx)))
        self.alpha_bar = float(self.ingredients.alpha_bar if alpha is None
                               else _positive("alpha", alpha))
        self._conic = info.conic
        self._delegate: MPC | None = None
        self.memory = _Memory()
        self._build(make_backend(solver, solver_settings, kind=model.kind))

    # -- construction --------------------------------------------------------------------------
    def _ingredients(self, ingredients: Any, P: ArrayLike | None, K: ArrayLike | None,
                     alpha: float | None) -> Any:
        if ingredients is not None:
            return ingredients
        if P is not None and K is not None and alpha is not None:
            from terminal_sets import TerminalIngredients

            return TerminalIngredients(kind=self.model.kind, K=np.asarray(K, dtype=float),
                                       P=np.asarray(P, dtype=float), kappa=float("nan"),
                                       kappa_bound=float("nan"), r1=float("nan"),
                                       alpha_bar=float(alpha), binding_constraint="user")
        from terminal_sets import compute_terminal_ingredients

        return compute_terminal_ingredients(self.model, self.Q, self.R)

    def _build(self, backend: Backend) -> None:
        opts = self.options
        m = self.model
        cone = self._conic and self.terminal == "ellipsoid"
        rows = {"ellipsoid": "cone" if cone else "cuts", "polytope": "polytope",
                "none": "none"}[self.terminal]
        self._polytope = None
        n_term = opts.n_cuts
        if rows == "polytope":
            from terminal_sets import inner_polytope

            self._polytope = inner_polytope(self.P_terminal, opts.terminal_facets)
            n_term = self._polytope.H.shape[0]
        self.layout = build_layout(m, N=self.N, Q=self.Q, R=self.R, terminal_rows=rows,
                                   n_term=n_term, polytope_facets=opts.polytope_facets,
                                   variant="conic" if self._conic else "qp")
        prob = QPProblem.empty(self.layout)
        self.problem = prob
        prob.set_state_boxes(m.x_lower, m.x_upper)
        prob.set_norm_polygons()
        prob.set_slack_bounds(np.inf if (opts.soft_terminal and rows != "none") else 0.0)
        self._u_lower, self._u_upper = m.u_lower, m.u_upper
        self._trust = opts.trust_region * (m.u_upper - m.u_lower)
        self._u_range = m.u_upper - m.u_lower
        self._set_weights(prob, opts.cold_start_proximal)
        self._C = m.C
        self._H_x, self._H_u = m.H_x, m.H_u
        self._writer = StepWriter(m, self.layout, self.dt, self.Q, self.R, self.P_terminal)
        self._no_cuts = np.zeros((max(self.layout.n_term, 1), m.nx))
        # scratch of the real-time step, reused (nothing that outlives a step points into it)
        self._U_shift = np.empty((self.N, m.nu))
        self._y_shifted = np.empty(self.layout.m)
        self._d_terminal = np.empty(m.nx)
        self._x_N_cols = np.ascontiguousarray(self.layout.x_cols[-1], dtype=np.int64)
        self._K_c = np.ascontiguousarray(self.K, dtype=float)
        self._P_c = np.ascontiguousarray(self.P_terminal, dtype=float)
        x_bar, u_bar = m.steady_state(np.zeros(3))
        U0 = np.tile(u_bar, (self.N, 1))
        self._writer.linearize(x_bar, U0)
        self._write_step(prob, x_bar, U0, x_bar, u_bar, self.alpha_bar, opts.proximal)
        if self._polytope is not None:
            prob.set_terminal_rows(self._polytope.H, self._polytope.h * self.alpha_bar
                                   + self._polytope.H @ x_bar)
        if rows == "cone":
            prob.terminal_cone = TerminalCone(L=np.linalg.cholesky(self.P_terminal),
                                              x_bar=x_bar, alpha=self.alpha_bar)
        # the values the workspace is set up with, for reset() (a conic solver equilibrates
        # its data at set-up: the same values give the same iterates as a new controller)
        self._pristine = (prob.q.copy(), prob.l.copy(), prob.u.copy(),
                          self.layout.P.data.copy(), self.layout.A.data.copy(),
                          None if prob.terminal_cone is None else prob.terminal_cone.x_bar.copy(),
                          None if prob.terminal_cone is None else prob.terminal_cone.alpha)
        backend.setup(prob)
        self.backend = backend
        self._current_prox = opts.cold_start_proximal
        # compile (or load) every kernel of the real-time step now, not in the first steps
        self._writer.read_plan(self._writer.z, U0, x_bar, x_bar, u_bar)
        tangent_cut_into(np.ones(m.nx), self.P_terminal, np.empty(m.nx))
        all_finite(self._writer.z)
        terminal_check(self._writer.z, self._x_N_cols, x_bar, self._P_c, self._d_terminal)
        shift_inputs_into(U0, x_bar, x_bar, u_bar, self._K_c, self._u_lower, self._u_upper,
                          self._U_shift)
        if rows == "cuts":
            self._write_cuts(x_bar, self.alpha_bar)
        # whatever the build's writes left in the memory (a cut, were the steady state's rollout
        # off x_bar), a new controller starts from nothing, exactly like a reset one
        self.memory = _Memory()

    def _set_weights(self, prob: QPProblem, proximal: float) -> None:
        prob.set_weights(Q=self.Q, R=self.R, P_terminal=self.P_terminal, dt=self.dt,
                         proximal=proximal, slack_quadratic=1.0)
        self._current_prox = proximal

    # -- public API ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous plan, the duals and the cuts (the next solve cold-starts).

        The solver's workspace is set up again too: OSQP adapts its step size ``rho`` from
        solve to solve, and a workspace that kept it would make the next run differ from a new
        controller's. After ``reset()`` the controller gives the same plans as a new one.
        """
        self.memory = _Memory()
        prob = self.problem
        q, lo, hi, P_x, A_x, cone_x_bar, cone_alpha = self._pristine
        prob.q[:], prob.l[:], prob.u[:] = q, lo, hi
        self.layout.P.data[:], self.layout.A.data[:] = P_x, A_x
        if prob.terminal_cone is not None:
            assert cone_x_bar is not None and cone_alpha is not None
            prob.terminal_cone.x_bar, prob.terminal_cone.alpha = cone_x_bar.copy(), cone_alpha
        self.backend.setup(prob)
        self._current_prox = self.options.cold_start_proximal
        if self._delegate is not None:
            self._delegate.reset()

    def solve(self, x0: ArrayLike, theta: ArrayLike, *, alpha: float | None = None) -> Plan:
        """Solve the OCP at the measured state ``x0`` for the rendezvous point ``theta``.

        Parameters
        ----------
        x0
            Measured state, shape (nx,).
        theta
            Rendezvous point in output space, shape (3,), in metres.
        alpha
            Terminal radius for this step (P-norm); default :attr:`alpha_bar`.

        Returns
        -------
        Plan
            Never raises on a failed QP: a failure gives ``plan.fallback = True``.
        """
        t_start = time.perf_counter()
        x0 = _vector("x0", x0, self.model.nx)
        theta_arr = _vector("theta", theta, 3)
        alpha_k = self.alpha_bar if alpha is None else _positive("alpha", alpha)
        x_bar, u_bar = self._H_x @ theta_arr, self._H_u @ theta_arr
        cold = self.memory.inputs is None
        out_of_reach = self.memory.slack > self.options.cut_tolerance * alpha_k
        if (not cold and out_of_reach and self.options.delegate_out_of_reach
                and self._cold_start_delegate() is not None):
            return self._delegated_step(x0, theta_arr, alpha_k, t_start)
        seeded = None
        delegate = self._cold_start_delegate() if cold else None
        cold_start_ms = 0.0
        if delegate is not None:
            # memory only: its workspace is the one MPC.reset() (or its build) left
            delegate.memory = _Memory()
            seeded = delegate.solve(x0, theta_arr, alpha=alpha_k)
            cold_start_ms = seeded.timing["total"]
            if not seeded.fallback:
                self.memory.inputs = seeded.inputs
                self.memory.nominal_terminal = seeded.nominal_states[-1]
                cold = False
        U_ref = (self._shifted_inputs(x_bar, u_bar, out=self._U_shift) if seeded is None
                 else seeded.inputs)
        timing = {"linearize": 0.0, "assemble": 0.0, "solve": 0.0, "in_solver": 0.0,
                  "predict": 0.0, "cold_start": cold_start_ms}
        iterations = qp_solves = resolves = 0
        max_sqp = self.options.cold_start_iterations if cold else self.options.sqp_iterations
        proximal = self.options.cold_start_proximal if cold else self.options.proximal
        result: SolveResult | None = None
        read: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray,
                    PlanNumbers] | None = None
        writer = self._writer
        sqp = 0
        for sqp in range(1, max_sqp + 1):
            t0 = time.perf_counter()
            writer.linearize(x0, U_ref)
            t1 = time.perf_counter()
            if proximal != self._current_prox:
                self._set_weights(self.problem, proximal)
            self._write_step(self.problem, x0, U_ref, x_bar, u_bar, alpha_k, proximal)
            t2 = time.perf_counter()
            self.backend.update(self.problem)
            self._warm_start()
            max_resolves = (self.options.cold_start_cut_resolves if cold
                            else self.options.max_cut_resolves)
            result, n_iter, n_solves, n_resolves, solver_ms = self._solve_with_cuts(
                x_bar, alpha_k, max_resolves)
            t3 = time.perf_counter()
            timing["linearize"] += 1e3 * (t1 - t0)
            timing["assemble"] += 1e3 * (t2 - t1)
            timing["solve"] += 1e3 * (t3 - t2)
            timing["in_solver"] += solver_ms
            iterations += n_iter
            qp_solves += n_solves
            resolves += n_resolves
            if not result.status.usable:
                break
            assert result.x is not None
            # the plan, its inputs projected on U (solver tolerances may leave one a hair
            # outside), their nonlinear rollout, the gap, the cost and the terminal distances
            read = writer.read_plan(result.x, U_ref, x0, x_bar, u_bar)
            U_ref = read[1]
            if not cold and sqp >= max_sqp:
                break
            if (cold and read[5].step < self.options.cold_start_tolerance
                    and read[5].gap < self.options.gap_tolerance):
                break
        assert result is not None
        t4 = time.perf_counter()
        fallback = not result.status.usable
        warm_start_reset = False
        if fallback or read is None:
            U_plan = self._fallback_inputs(x_bar, u_bar)
            self.memory.fallbacks += 1
            if self.memory.fallbacks >= self.options.max_fallbacks:
                logger.warning("%s: %d consecutive fallbacks, warm start reset",
                               self.model.kind, self.memory.fallbacks)
                inputs = self.memory.inputs
                self.memory = _Memory(inputs=inputs)  # duals, primal and cuts forgotten
                warm_start_reset = True
            X_nom = rollout(self.model, x0, U_plan, self.dt)
            X_plan, Y_nom = X_nom, X_nom @ self._C.T
            Y = Y_nom
            P = self.P_terminal
            dN = X_nom[-1] - x_bar
            numbers = PlanNumbers(
                gap=0.0, cost=paper_cost(X_nom, U_plan, x_bar, u_bar, self.Q, self.R, P,
                                         self.dt),
                distance=float(np.sqrt(max(dN @ P @ dN, 0.0))),
                nominal_distance=float(np.sqrt(max(dN @ P @ dN, 0.0))), step=0.0, slack=0.0)
        else:
            assert result.x is not None
            X_plan, U_plan, X_nom, Y, Y_nom, numbers = read
            self.memory.fallbacks = 0
            self.memory.y = result.y
        slack = max(numbers.slack, 0.0)
        self.memory.inputs = U_plan
        self.memory.nominal_terminal = X_nom[-1]
        self.memory.slack = slack
        report = self._terminal_report(numbers, alpha_k, slack, resolves)
        t5 = time.perf_counter()
        timing["predict"] = 1e3 * (t5 - t4)
        timing["total"] = 1e3 * (t5 - t_start)
        return Plan(states=X_plan, inputs=U_plan, outputs=Y, nominal_states=X_nom,
                    nominal_outputs=Y_nom, status=result.status, iterations=iterations,
                    qp_solves=qp_solves, sqp_iterations=sqp, timing=timing,
                    prediction_gap=numbers.gap, terminal=report, fallback=fallback,
                    warm_start_reset=warm_start_reset, solver=self.solver, cost=numbers.cost,
                    theta=theta_arr, x_bar=x_bar, u_bar=u_bar)

    # -- steps ---------------------------------------------------------------------------------
    def _delegated_step(self, x0: FloatArray, theta: FloatArray, alpha: float,
                        t_start: float) -> Plan:
        """One real-time step on the conic delegate while the terminal set is out of reach.

        Only with ``MPCOptions.delegate_out_of_reach``. With the exact-penalty slack active the
        terminal multiplier equals ``slack_weight``; for a large weight ADMM then needs hundreds
        to thousands of iterations, where the interior-point delegate solves the same step
        (exact cone, same reference) in about ten. Back on the chosen backend as soon as the
        plan reaches the set (slack zero).
        """
        delegate = self._delegate
        assert delegate is not None
        delegate.memory = _Memory(inputs=self.memory.inputs,
                                  nominal_terminal=self.memory.nominal_terminal)
        plan = delegate.solve(x0, theta, alpha=alpha)
        self.memory.inputs = plan.inputs
        self.memory.nominal_terminal = plan.nominal_states[-1]
        self.memory.slack = plan.terminal.slack
        timing = dict(plan.timing)
        timing["total"] = 1e3 * (time.perf_counter() - t_start)
        return replace(plan, timing=timing, solver=delegate.solver)

    def _cold_start_delegate(self) -> MPC | None:
        """The conic MPC that converges the cold start for a cutting-plane backend, if any."""
        choice = self.options.cold_start_solver
        if choice == "auto":
            use = self.layout.terminal_rows == "cuts"
            choice = "clarabel"
        else:
            use = choice != self.solver
        if not use:
            return None
        if self._delegate is None:
            self._delegate = MPC(self.model, horizon=self.horizon, dt=self.dt, Q=self.Q,
                                 R=self.R, solver=choice, terminal=self.terminal,
                                 terminal_weight=self.P_terminal, terminal_gain=self.K,
                                 alpha=self.alpha_bar, ingredients=self.ingredients,
                                 options=replace(self.options, cold_start_solver=choice))
        return self._delegate

    def _shifted_inputs(self, x_bar: FloatArray, u_bar: FloatArray,
                        out: FloatArray | None = None) -> FloatArray:
        """Previous inputs shifted by one step, the terminal feedback appended, clipped to U.

        Into ``out`` (N, nu) if given (the real-time step's scratch), else a new array.
        """
        mem = self.memory
        if mem.inputs is None:
            return np.tile(u_bar, (self.N, 1))
        assert mem.nominal_terminal is not None
        U = np.empty((self.N, self.model.nu)) if out is None else out
        shift_inputs_into(mem.inputs, mem.nominal_terminal, x_bar, u_bar, self._K_c,
                          self._u_lower, self._u_upper, U)
        return U

    def _fallback_inputs(self, x_bar: FloatArray, u_bar: FloatArray) -> FloatArray:
        """The candidate of the feasibility proof: shifted plan plus terminal feedback."""
        return self._shifted_inputs(x_bar, u_bar)

    def _write_step(self, prob: QPProblem, x0: FloatArray, U_ref: FloatArray,
                    x_bar: FloatArray, u_bar: FloatArray, alpha: float, proximal: float) -> None:
        """Write the QP of the last ``self._writer.linearize`` (and its terminal rows)."""
        prob.A_changed = True
        if self.layout.terminal_rows == "cuts":
            # the remembered cuts stay (valid for any centre and radius); the reference's
            # terminal state adds one, all in the same compiled call
            mem = self.memory
            if mem.cut_G is None:
                mem.cut_G = np.zeros((self.layout.n_term, self.model.nx))
            slot = mem.cut_count % self.layout.n_term
            if self._writer.assemble(prob.q, prob.l, prob.u, x0, U_ref, x_bar, u_bar, proximal,
                                     self.options.slack_weight, self._trust,
                                     cuts=(mem.cut_G, mem.cut_count, alpha)):
                mem.cut_count += 1
                mem.fresh_slots.append(slot)
            return
        self._writer.assemble(prob.q, prob.l, prob.u, x0, U_ref, x_bar, u_bar, proximal,
                              self.options.slack_weight, self._trust)
        if prob.terminal_cone is not None:
            prob.terminal_cone.x_bar = x_bar
            prob.terminal_cone.alpha = alpha
        elif self._polytope is not None:
            pt = self._polytope
            offset = pt.h * alpha + pt.H @ x_bar
            prob.u[self.layout.rows_term] = offset

    # -- cutting planes ------------------------------------------------------------------------
    def _add_cut(self, d: FloatArray) -> bool:
        """Remember the tangent cut in the direction ``d`` (false for ``d = 0``)."""
        # Stable slots: a cut keeps its row (and so its dual) until the oldest is overwritten,
        # which keeps the dual warm start meaningful; the overwritten row's dual restarts at 0.
        mem = self.memory
        if mem.cut_G is None:
            mem.cut_G = np.zeros((self.layout.n_term, self.model.nx))
        slot = mem.cut_count % self.layout.n_term
        if not tangent_cut_into(np.ascontiguousarray(d), self.P_terminal, mem.cut_G[slot]):
            return False
        mem.cut_count += 1
        mem.fresh_slots.append(slot)
        return True

    def _n_cuts(self) -> int:
        return min(self.memory.cut_count, self.layout.n_term)

    def _write_cuts(self, x_bar: FloatArray, alpha: float) -> None:
        """Rows ``g^T x_N - s <= alpha + g^T x_bar`` of the remembered cuts; the rest free."""
        G = self.memory.cut_G
        if G is None:
            G = self._no_cuts
        write_cut_rows(self.layout.A.data, self.layout.pos_cut, self.problem.l,
                       self.problem.u, self.layout.rows_term, G, self._n_cuts(), x_bar,
                       float(alpha))
        self.problem.A_changed = True

    def _solve_with_cuts(self, x_bar: FloatArray, alpha: float, max_resolves: int,
                         ) -> tuple[SolveResult, int, int, int, float]:
        """Solve, adding tangent cuts while the plan leaves the ellipsoid; the last result,
        iterations, QP solves, re-solves and the solver's own time (ms) summed over the solves.
        """
        result = self.backend.solve()
        iterations = max(result.iterations, 0)
        solver_ms = result.solver_ms
        solves = 1
        resolves = 0
        if self.layout.terminal_rows != "cuts":
            return result, iterations, solves, resolves, solver_ms
        tol = self.options.cut_tolerance
        d = self._d_terminal
        while result.status.usable and resolves < max_resolves:
            assert result.x is not None
            dist2, slack = terminal_check(result.x, self._x_N_cols, x_bar, self._P_c, d)
            slack = max(slack, 0.0)
            # the constraint is ||d||_P <= alpha + s: accept a relative miss of its radius
            if dist2 <= ((alpha + slack) * (1.0 + tol)) ** 2:
                break
            if not self._add_cut(d):
                break
            self._write_cuts(x_bar, alpha)
            self.backend.update(self.problem)
            self.backend.warm_start(result.x, self._fresh_duals(result.y))
            result = self.backend.solve()
            iterations += max(result.iterations, 0)
            solver_ms += result.solver_ms
            solves += 1
            resolves += 1
        return result, iterations, solves, resolves, solver_ms

    def _warm_start(self) -> None:
        """Primal: the reference (slack 0) from the writer; duals: the previous ones, shifted."""
        if not self.backend.warm_startable:
            return
        y_prev = self.memory.y
        # mode="clip" writes straight into the buffer (the indices are valid by construction)
        y = None if y_prev is None else np.take(y_prev, self.layout.y_shift,
                                                out=self._y_shifted, mode="clip")
        # consume the fresh slots also without duals: left over, they would zero valid duals
        self.backend.warm_start(self._writer.z, self._fresh_duals(y))

    def _fresh_duals(self, y: FloatArray | None) -> FloatArray | None:
        """Duals for a warm start, zeroed on the cut rows that now hold a new cut."""
        fresh = self.memory.fresh_slots
        if y is not None and fresh:
            y = y.copy()
            y[self.layout.rows_term[fresh]] = 0.0
        fresh.clear()
        return y

    # -- results -------------------------------------------------------------------------------
    def _terminal_report(self, numbers: PlanNumbers, alpha: float, slack: float,
                         resolves: int) -> TerminalReport:
        dist = numbers.distance
        if self.terminal == "none":
            ok = True
        elif self.layout.terminal_rows == "cuts":
            ok = dist <= alpha * (1.0 + self.options.cut_tolerance)
        else:
            ok = dist <= alpha * (1.0 + 1e-3) + 1e-6
        cuts = self._n_cuts() if self.layout.terminal_rows == "cuts" else 0
        return TerminalReport(mode=self.terminal, alpha=alpha, distance=dist,
                              nominal_distance=numbers.nominal_distance, hard_satisfied=ok,
                              miss=max(0.0, dist - alpha), slack=slack, cuts=cuts,
                              resolves=resolves)


def _options_from_mapping(values: Mapping[str, Any]) -> MPCOptions:
    known = set(MPCOptions.__dataclass_fields__)
    unknown = sorted(set(values) - known)
    if unknown:
        raise bad_value("options", unknown[0], f"one of {', '.join(sorted(known))}")
    return MPCOptions(**dict(values))


def _positive(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise bad_value(name, value, "a positive number") from None
    if not (np.isfinite(v) and v > 0):
        raise bad_value(name, value, "a positive finite number")
    return v


def _vector(name: str, value: ArrayLike, size: int) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (size,):
        raise DimensionError(f"{name}: got shape {arr.shape}, expected ({size},)")
    if not all_finite(arr):
        raise bad_value(name, arr.tolist(), "finite values")
    return arr


def _matrix(name: str, value: ArrayLike, shape: Sequence[int]) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != tuple(shape):
        raise DimensionError(f"{name}: got shape {arr.shape}, expected {tuple(shape)}")
    if not np.all(np.isfinite(arr)):
        raise ConfigError(f"{name}: expected finite entries")
    return arr
