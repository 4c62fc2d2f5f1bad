"""Baselines of the timing benchmark: what a user would otherwise pick.

:class:`IpoptNMPC`
    The full nonlinear MPC, solved by IPOPT through CasADi at its best configuration (an SX
    graph of multiple shooting, ``expand=True``, warm start from the shifted previous primal
    and dual solution with ``warm_start_init_point`` and a small ``mu_init``). Same model
    equations (the model module's own ``rhs`` kernel traced on CasADi symbols), same RK4 map,
    horizon, weights and constraints as :class:`ltv_mpc.MPC`, with the exact speed norm and the
    exact terminal ellipsoid.
:class:`QpmpcLTV`
    qpmpc, the LTV-MPC library of the qpsolvers ecosystem, fed the same linearization (exact RK4
    sensitivities along the shifted previous plan) and solved by DAQP: without the speed norm,
    and with the terminal inner polytope (hard) in place of the ellipsoid (an easier QP).

Both share ``solve(x0, theta) -> BaselinePlan`` and ``reset()``, and
:func:`closed_loop` runs either one on the RK4 plant. The cost is the paper's eq. 5 with the
integral by the rectangle rule,

.. math::

    \\sum_{k=0}^{N-1} \\delta \\left(\\|x_k - \\bar x\\|_Q^2 + \\|u_k - \\bar u\\|_R^2\\right)
    + \\|x_N - \\bar x\\|_P^2,

subject to ``x_{k+1} = RK4(x_k, u_k, delta)``, the input box on ``u_0 .. u_{N-1}``, the state box
and the norm constraints on ``x_1 .. x_N``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from ltv_mpc.discretize import linearize, rk4_into, rk4_step, rollout
from ltv_mpc.errors import DimensionError, bad_value
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.validation import horizon_steps as _horizon_steps
from ltv_mpc.validation import positive as _positive
from ltv_mpc.validation import vector as _vector
from ltv_mpc.validation import weight_matrix

BASELINE_EXTRA_HINT = "pip install 'ltv-mpc[baseline]'"

#: IPOPT options of the warm-started solver (the cold solver uses IPOPT's defaults). Measured on
#: the quadcopter at N = 30 (30-step closed loop from 5 m up): with the fixed (monotone) barrier
#: strategy, mu_init 1e-3 / 1e-4 / 1e-5 take a median of 12 / 9 / 6 iterations per step; the
#: adaptive strategy takes 3 with mu_init 1e-4 or 1e-5. Single shooting was 3x slower per step
#: (dense Hessian, about 11 ms per iteration against 1-2 ms).
WARM_START_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "mu_strategy": "adaptive",
    "mu_init": 1e-4,
    "warm_start_bound_push": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}


def baseline_available() -> tuple[bool, str]:
    """Whether the baselines can run: casadi, qpmpc and daqp importable.

    Returns
    -------
    available : bool
        True when every baseline package imports.
    reason : str
        One line naming what is missing and how to install it; empty when available.
    """
    missing = []
    for name in ("casadi", "qpmpc", "daqp"):
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        return False, f"baselines need {', '.join(missing)}: {BASELINE_EXTRA_HINT}"
    return True, ""


@dataclass(frozen=True, kw_only=True)
class BaselinePlan:
    """The result of one baseline MPC step.

    Attributes
    ----------
    first_input
        The input to apply now, shape (nu,).
    inputs
        Planned inputs ``u_0 .. u_{N-1}``, shape (N, nu).
    states
        Planned states ``x_0 .. x_N``, shape (N + 1, nx): the NLP's states for IPOPT, the
        linear prediction for qpmpc.
    status
        The solver's own status text.
    success
        Whether the solver reports success.
    iterations
        IPOPT iterations, or the number of linearize-and-solve rounds for qpmpc.
    slack
        Terminal-constraint slack ``s`` (0 when the hard terminal set is met or absent).
    linearize_ms
        Wall time of rollouts and linearizations, in milliseconds (0 for IPOPT, whose
        derivatives are part of its solve).
    solve_ms
        Wall time of the solver call, in milliseconds (qpmpc: problem and QP build included).
    total_ms
        Wall time of the whole :meth:`solve` call, in milliseconds.
    """

    first_input: FloatArray
    inputs: FloatArray
    states: FloatArray
    status: str
    success: bool
    iterations: int
    slack: float
    linearize_ms: float
    solve_ms: float
    total_ms: float

    @property
    def timing(self) -> dict[str, float]:
        """Milliseconds: ``linearize``, ``solve`` and ``total``."""
        return {"linearize": self.linearize_ms, "solve": self.solve_ms, "total": self.total_ms}


class BaselineController(Protocol):
    """What :func:`closed_loop` needs from a controller."""

    def solve(self, x0: ArrayLike, theta: ArrayLike) -> BaselinePlan: ...

    def reset(self) -> None: ...


# -- shared helpers --------------------------------------------------------------------------------
def _shift(blocks: FloatArray) -> FloatArray:
    """Drop the first stage, repeat the last: shape (N, m) -> (N, m)."""
    return np.concatenate([blocks[1:], blocks[-1:]], axis=0)


# -- CasADi model --------------------------------------------------------------------------------
@contextlib.contextmanager
def _casadi_numpy_calls() -> Iterator[None]:
    """Let the model kernels' ``np.tan(x[i])`` on SX symbols return SX, without a warning.

    CasADi >= 3.8 warns (FutureWarning) on numpy ufuncs applied to its values unless a numpy
    mode is chosen; mode -1 keeps the documented legacy result (a casadi expression) silently.
    The previous mode is restored on exit.
    """
    import casadi as ca

    options = ca.GlobalOptions
    if not hasattr(options, "setNumpyMode"):
        yield
        return
    previous = options.getNumpyMode()
    options.setNumpyMode(-1)
    try:
        yield
    finally:
        options.setNumpyMode(previous)


def casadi_dynamics(model: Model) -> Any:
    """The model's ``f(x, u)`` as a CasADi SX function, traced from its own ``rhs`` kernel.

    The kernel (e.g. :func:`ltv_mpc.models.quadcopter.quadcopter_rhs`) indexes ``x[i]`` and calls
    numpy functions, which dispatch to CasADi on SX symbols, so the equations are the same
    source as :meth:`Model.f` and the compiled real-time kernels.

    Returns
    -------
    casadi.Function
        ``f(x, u) -> xdot`` with ``x`` of size nx and ``u`` of size nu.
    """
    import casadi as ca

    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.nu)
    out: list[Any] = [0.0] * model.nx
    params = [float(v) for v in model.parameter_vector()]
    with _casadi_numpy_calls():
        type(model).rhs_kernel(x, u, params, out)
    return ca.Function("f", [x, u], [ca.vertcat(*out)], ["x", "u"], ["xdot"])


def casadi_rk4(model: Model, h: float) -> Any:
    """One RK4 step of length ``h`` seconds as a CasADi SX function: :mod:`discretize`'s own.

    Returns
    -------
    casadi.Function
        ``F(x, u) -> x_next``.
    """
    import casadi as ca

    x = ca.SX.sym("x", model.nx)
    u = ca.SX.sym("u", model.nu)
    params = [float(v) for v in model.parameter_vector()]
    x_next, k, xs = (ca.SX.zeros(model.nx) for _ in range(3))
    with _casadi_numpy_calls():  # the project's one RK4, traced on SX symbols
        rk4_into(type(model).rhs_kernel, x, u, params, float(h), None, False, x_next, k, xs)
    return ca.Function("F", [x, u], [x_next], ["x", "u"], ["x_next"])


# -- IPOPT nonlinear MPC ---------------------------------------------------------------------------
@dataclass
class _IpoptMemory:
    w: FloatArray
    lam_x: FloatArray
    lam_g: FloatArray


class IpoptNMPC:
    """Full nonlinear MPC solved by IPOPT through CasADi (multiple shooting, SX, expanded).

    The NLP, built once, has the decision vector ``w = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N,
    s]`` and the parameters ``(x_0, x_bar, u_bar, alpha)``:

    .. math::

        \\min \\sum_{k=0}^{N-1} \\delta (\\|x_k - \\bar x\\|_Q^2 + \\|u_k - \\bar u\\|_R^2)
        + \\|x_N - \\bar x\\|_P^2 + \\rho s
        \\quad \\text{s.t.} \\quad x_{k+1} = F(x_k, u_k),\\ u_k \\in \\mathcal U,\\
        x_{k+1} \\in \\mathcal X,\\ \\|v_{k+1}\\|^2 \\le v_{\\max}^2,\\
        (x_N - \\bar x)^T P (x_N - \\bar x) \\le (\\alpha + s)^2,\\ s \\ge 0,

    which with ``alpha > 0`` is exactly the MPC's ``||x_N - x_bar||_P <= alpha + s``.

    Parameters
    ----------
    model
        The vehicle model.
    horizon
        Prediction horizon ``T``, in seconds (a multiple of ``dt``).
    dt
        Sampling period, in seconds.
    Q, R
        Stage weights: diagonals or full matrices, positive definite.
    P
        Terminal weight, shape (nx, nx).
    alpha
        Default terminal radius (P-norm).
    slack_weight
        Linear cost ``rho`` of the terminal slack.
    terminal
        Whether the terminal constraint is imposed (the terminal cost always is).
    ipopt_options
        IPOPT options (without the ``ipopt.`` prefix) applied to both the cold-start and the
        warm-start solver, after the defaults.
    """

    def __init__(self, model: Model, *, horizon: float, dt: float, Q: ArrayLike, R: ArrayLike,
                 P: ArrayLike, alpha: float, slack_weight: float = 1e4, terminal: bool = True,
                 ipopt_options: Mapping[str, Any] | None = None) -> None:
        self.model = model
        self.dt = float(dt)
        self.N = _horizon_steps(float(horizon), self.dt)
        self.Q = weight_matrix("Q", Q, model.nx)
        self.R = weight_matrix("R", R, model.nu)
        self.P = weight_matrix("P", P, model.nx)
        self.alpha = _positive("alpha", alpha)
        self.slack_weight = _positive("slack_weight", slack_weight)
        self.terminal = bool(terminal)
        self._n_norm = len(model.norm_constraints)
        nlp = self._build_nlp()
        extra = dict(ipopt_options or {})
        self.ipopt_options = extra
        self._cold = self._make_solver("nmpc_cold", nlp, extra)
        self._warm = self._make_solver("nmpc_warm", nlp, {**WARM_START_OPTIONS, **extra})
        self._bounds = self._build_bounds()
        self._memory: _IpoptMemory | None = None

    # -- construction ------------------------------------------------------------------------
    def _build_nlp(self) -> dict[str, Any]:
        import casadi as ca

        m, N, dt = self.model, self.N, self.dt
        F = casadi_rk4(m, dt)
        x0 = ca.SX.sym("x0", m.nx)
        x_bar = ca.SX.sym("x_bar", m.nx)
        u_bar = ca.SX.sym("u_bar", m.nu)
        alpha = ca.SX.sym("alpha")
        Q, R, P = ca.DM(self.Q), ca.DM(self.R), ca.DM(self.P)
        w: list[Any] = []
        g: list[Any] = []
        cost: Any = 0
        x_k = x0
        for k in range(N):
            u_k = ca.SX.sym(f"u{k}", m.nu)
            x_next = ca.SX.sym(f"x{k + 1}", m.nx)
            w += [u_k, x_next]
            dx, du = x_k - x_bar, u_k - u_bar
            cost += dt * (ca.bilin(Q, dx, dx) + ca.bilin(R, du, du))
            g.append(x_next - F(x_k, u_k))
            g += [ca.sumsqr(x_next[list(nc.indices)]) for nc in m.norm_constraints]
            x_k = x_next
        d_N = x_k - x_bar
        terminal_value = ca.bilin(P, d_N, d_N)
        cost += terminal_value
        if self.terminal:
            s = ca.SX.sym("s")
            w.append(s)
            g.append(terminal_value - (alpha + s) ** 2)
            cost += self.slack_weight * s
        return {"x": ca.vertcat(*w), "p": ca.vertcat(x0, x_bar, u_bar, alpha),
                "f": cost, "g": ca.vertcat(*g)}

    @staticmethod
    def _make_solver(name: str, nlp: dict[str, Any], ipopt: Mapping[str, Any]) -> Any:
        import casadi as ca

        options = {"print_level": 0, "sb": "yes", **ipopt}
        return ca.nlpsol(name, "ipopt", nlp, {"expand": True, "print_time": False,
                                               "ipopt": options})

    def _build_bounds(self) -> dict[str, FloatArray]:
        m, N = self.model, self.N
        stage_lo = np.concatenate([m.u_lower, m.x_lower])
        stage_hi = np.concatenate([m.u_upper, m.x_upper])
        tail = 1 if self.terminal else 0
        lbx = np.concatenate([np.tile(stage_lo, N), np.zeros(tail)])
        ubx = np.concatenate([np.tile(stage_hi, N), np.full(tail, np.inf)])
        g_hi = np.concatenate([np.zeros(m.nx), [nc.bound**2 for nc in m.norm_constraints]])
        g_lo = np.concatenate([np.zeros(m.nx), np.full(self._n_norm, -np.inf)])
        lbg = np.concatenate([np.tile(g_lo, N), np.full(tail, -np.inf)])
        ubg = np.concatenate([np.tile(g_hi, N), np.zeros(tail)])
        return {"lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}

    # -- public API ------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the previous solution: the next solve cold-starts."""
        self._memory = None

    def solve(self, x0: ArrayLike, theta: ArrayLike, alpha: float | None = None) -> BaselinePlan:
        """Solve the NLP at the measured state ``x0`` for the rendezvous point ``theta``.

        Parameters
        ----------
        x0
            Measured state, shape (nx,).
        theta
            Rendezvous point, shape (3,), in metres.
        alpha
            Terminal radius for this step (P-norm); default the constructor's ``alpha``.

        Returns
        -------
        BaselinePlan
            IPOPT's last iterate; ``success`` is False when IPOPT did not converge (and the next
            call then cold-starts).
        """
        t_start = time.perf_counter()
        m = self.model
        x0 = _vector("x0", x0, m.nx)
        x_bar, u_bar = m.steady_state(_vector("theta", theta, 3))
        alpha_k = self.alpha if alpha is None else _positive("alpha", alpha)
        params = np.concatenate([x0, x_bar, u_bar, [alpha_k]])
        args: dict[str, Any] = {"p": params, **self._bounds}
        if self._memory is None:
            solver = self._cold
            args["x0"] = self._cold_guess(x0, x_bar, u_bar, alpha_k)
        else:
            solver = self._warm
            args["x0"], args["lam_x0"], args["lam_g0"] = self._shifted_memory()
        t0 = time.perf_counter()
        sol = solver(**args)
        t1 = time.perf_counter()
        stats = solver.stats()
        w = np.asarray(sol["x"], dtype=float).ravel()
        success = bool(stats.get("success", False))
        self._memory = _IpoptMemory(
            w=w, lam_x=np.asarray(sol["lam_x"], dtype=float).ravel(),
            lam_g=np.asarray(sol["lam_g"], dtype=float).ravel()) if success else None
        U, X = self._unpack(w, x0)
        return BaselinePlan(first_input=U[0].copy(), inputs=U, states=X,
                            status=str(stats.get("return_status", "unknown")), success=success,
                            iterations=max(int(stats.get("iter_count", -1)), -1),
                            slack=float(max(w[-1], 0.0)) if self.terminal else 0.0,
                            linearize_ms=0.0, solve_ms=1e3 * (t1 - t0),
                            total_ms=1e3 * (time.perf_counter() - t_start))

    # -- warm and cold starts ----------------------------------------------------------------
    def _cold_guess(self, x0: FloatArray, x_bar: FloatArray, u_bar: FloatArray,
                    alpha: float) -> FloatArray:
        """Rest guess: ``u_bar`` held over the horizon and its RK4 rollout from ``x0``."""
        m = self.model
        U = np.tile(np.clip(u_bar, m.u_lower, m.u_upper), (self.N, 1))
        X = rollout(m, x0, U, self.dt)
        blocks = np.hstack([U, X[1:]]).ravel()
        if not self.terminal:
            return blocks
        d = X[-1] - x_bar
        s = max(0.0, float(np.sqrt(d @ self.P @ d)) - alpha)
        return np.concatenate([blocks, [s]])

    def _shifted_memory(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        mem = self._memory
        assert mem is not None
        m, N = self.model, self.N
        tail = 1 if self.terminal else 0
        n_w, n_g = N * (m.nx + m.nu), N * (m.nx + self._n_norm)

        def shift(v: FloatArray, n: int, width: int) -> FloatArray:
            return np.concatenate([_shift(v[:n].reshape(N, width)).ravel(), v[n:n + tail]])

        return (shift(mem.w, n_w, m.nx + m.nu), shift(mem.lam_x, n_w, m.nx + m.nu),
                shift(mem.lam_g, n_g, m.nx + self._n_norm))

    def _unpack(self, w: FloatArray, x0: FloatArray) -> tuple[FloatArray, FloatArray]:
        m, N = self.model, self.N
        blocks = w[:N * (m.nx + m.nu)].reshape(N, m.nu + m.nx)
        U = blocks[:, :m.nu].copy()
        X = np.vstack([x0, blocks[:, m.nu:]])
        return U, X


# -- qpmpc LTV-MPC ---------------------------------------------------------------------------------
class QpmpcLTV:
    """qpmpc's LTV-MPC fed the same linearization, solved by a qpsolvers backend (DAQP).

    qpmpc's problem has scalar weights, no affine term, and stage constraints on ``x_0 ..
    x_{N-1}`` only, so the LTV-MPC is handed to it in weighted deviation coordinates along the
    reference ``(X_ref, U_ref)``, the shifted previous plan rolled out from ``x0``:

    .. math::

        z_k = W_k (x_k - x^{ref}_k),\\quad v_k = W_R (u_k - u^{ref}_k),\\quad
        W_k^T W_k = \\delta Q\\ (k < N),\\ W_N^T W_N = P,\\ W_R^T W_R = \\delta R,

    for which the weights are all 1, the affine term vanishes (the reference is a rollout), the
    transitions are ``W_{k+1} A_k W_k^{-1}`` and ``W_{k+1} B_k W_R^{-1}``, and the state box on
    ``x_{k+1}`` is written as a stage-``k`` constraint through the linearized dynamics. The
    problem is therefore the LTV-MPC's QP without the speed norm (a second-order cone qpmpc
    cannot express) and, in place of the terminal ellipsoid with its slack, optionally its
    inner polytope as a hard constraint (``terminal_polytope``): an easier problem than ours.

    Parameters
    ----------
    model
        The vehicle model.
    horizon
        Prediction horizon ``T``, in seconds (a multiple of ``dt``).
    dt
        Sampling period, in seconds.
    Q, R
        Stage weights: diagonals or full matrices, positive definite.
    P
        Terminal weight, shape (nx, nx).
    solver
        qpsolvers backend name.
    sqp_iterations
        Linearize-and-solve rounds per call: 1 is the real-time iteration; more iterate a
        Gauss-Newton SQP at the same ``x0`` (its fixed point is the NLP's optimum).
    terminal_polytope
        ``(H, h)``: the terminal set ``H (x_N - x_bar) <= alpha h`` (the inner polytope of the
        ellipsoid, :func:`terminal_sets.inner_polytope`), written as stage ``N - 1`` rows
        through the linearized dynamics; None for no terminal set. qpmpc's decision variables
        are the inputs only, so the set is hard: on a step where the QP with it is infeasible
        the QP is solved again without it (status ``"solved_without_terminal"``).
    alpha
        Terminal radius (P-norm) of the polytope.
    """

    def __init__(self, model: Model, *, horizon: float, dt: float, Q: ArrayLike, R: ArrayLike,
                 P: ArrayLike, solver: str = "daqp", sqp_iterations: int = 1,
                 terminal_polytope: tuple[ArrayLike, ArrayLike] | None = None,
                 alpha: float = 1.0) -> None:
        self.model = model
        self.dt = float(dt)
        self.N = _horizon_steps(float(horizon), self.dt)
        self.Q = weight_matrix("Q", Q, model.nx)
        self.R = weight_matrix("R", R, model.nu)
        self.P = weight_matrix("P", P, model.nx)
        self.solver = solver
        if not (isinstance(sqp_iterations, int) and sqp_iterations >= 1):
            raise bad_value("sqp_iterations", sqp_iterations, "an integer >= 1")
        self.sqp_iterations = sqp_iterations
        self._W_q = np.linalg.cholesky(self.dt * self.Q).T
        self._W_r = np.linalg.cholesky(self.dt * self.R).T
        self._W_p = np.linalg.cholesky(self.P).T
        self._W_q_inv = np.linalg.inv(self._W_q)
        self._W_r_inv = np.linalg.inv(self._W_r)
        self._W_p_inv = np.linalg.inv(self._W_p)
        self._W_next = np.stack([self._W_q] * (self.N - 1) + [self._W_p])
        eye = np.eye(model.nx)
        self._upper = np.flatnonzero(np.isfinite(model.x_upper))
        self._lower = np.flatnonzero(np.isfinite(model.x_lower))
        self._S = np.vstack([eye[self._upper], -eye[self._lower]])
        self._input_rows = np.vstack([self._W_r_inv, -self._W_r_inv])
        self._inputs: FloatArray | None = None
        self.alpha = _positive("alpha", alpha)
        self.terminal_polytope: tuple[FloatArray, FloatArray] | None = None
        if terminal_polytope is not None:
            H = np.asarray(terminal_polytope[0], dtype=float)
            h = np.asarray(terminal_polytope[1], dtype=float)
            if H.ndim != 2 or H.shape[1] != model.nx or h.shape != (H.shape[0],):
                raise DimensionError(f"terminal_polytope: got H {H.shape}, h {h.shape}, "
                                     f"expected (m, {model.nx}) and (m,)")
            self.terminal_polytope = (H, h)

    def reset(self) -> None:
        """Forget the previous plan: the next solve starts from ``u_bar`` held."""
        self._inputs = None

    def solve(self, x0: ArrayLike, theta: ArrayLike) -> BaselinePlan:
        """Linearize along the shifted previous plan, solve qpmpc's QP, recover the plan.

        Parameters
        ----------
        x0
            Measured state, shape (nx,).
        theta
            Rendezvous point, shape (3,), in metres.

        Returns
        -------
        BaselinePlan
            On a failed QP, ``success`` is False and the plan is the reference (shifted
            previous plan rolled out).
        """
        t_start = time.perf_counter()
        m = self.model
        x0 = _vector("x0", x0, m.nx)
        x_bar, u_bar = m.steady_state(_vector("theta", theta, 3))
        if self._inputs is None:
            U_ref = np.tile(np.clip(u_bar, m.u_lower, m.u_upper), (self.N, 1))
        else:
            U_ref = _shift(self._inputs)
        linearize_ms = solve_ms = 0.0
        status, success = "not solved", False
        X_plan = U_plan = None
        rounds = 0
        for _ in range(self.sqp_iterations):
            rounds += 1
            t0 = time.perf_counter()
            X_ref = rollout(m, x0, U_ref, self.dt)
            A, B, _ = linearize(m, X_ref, U_ref, self.dt)
            t1 = time.perf_counter()
            status = "solved"
            plan = self._solve_qp(A, B, X_ref, U_ref, x_bar, u_bar,
                                  terminal=self.terminal_polytope is not None)
            if plan is None and self.terminal_polytope is not None:
                plan = self._solve_qp(A, B, X_ref, U_ref, x_bar, u_bar, terminal=False)
                status = "solved_without_terminal"
            solve_ms += 1e3 * (time.perf_counter() - t1)
            linearize_ms += 1e3 * (t1 - t0)
            success = plan is not None
            status = status if success else "failed"
            if plan is None:
                X_plan, U_plan = X_ref, U_ref
                break
            X_plan, U_plan = plan
            U_ref = U_plan
        assert X_plan is not None and U_plan is not None
        self._inputs = U_plan if success else None
        return BaselinePlan(first_input=U_plan[0].copy(), inputs=U_plan, states=X_plan,
                            status=status, success=success, iterations=rounds, slack=0.0,
                            linearize_ms=linearize_ms, solve_ms=solve_ms,
                            total_ms=1e3 * (time.perf_counter() - t_start))

    def _solve_qp(self, A: FloatArray, B: FloatArray, X_ref: FloatArray, U_ref: FloatArray,
                  x_bar: FloatArray, u_bar: FloatArray, *, terminal: bool = False,
                  ) -> tuple[FloatArray, FloatArray] | None:
        """Build qpmpc's problem in weighted deviation coordinates and solve it.

        With ``terminal``, stage ``N - 1`` gets the rows of the terminal polytope on
        ``x_N = X_ref[N] + A_{N-1} dx_{N-1} + B_{N-1} du_{N-1}``.
        """
        from qpmpc import MPCProblem, solve_mpc

        m, N = self.model, self.N
        A_z = self._W_next @ A @ self._W_q_inv
        B_z = self._W_next @ B @ self._W_r_inv
        n_u_rows = self._input_rows.shape[0]
        C = np.zeros((N, n_u_rows + self._S.shape[0], m.nx))
        C[:, n_u_rows:] = self._S @ A @ self._W_q_inv
        D = np.empty((N, n_u_rows + self._S.shape[0], m.nu))
        D[:, :n_u_rows] = self._input_rows
        D[:, n_u_rows:] = self._S @ B @ self._W_r_inv
        X_next = X_ref[1:]
        e = np.hstack([m.u_upper - U_ref, U_ref - m.u_lower,
                       m.x_upper[self._upper] - X_next[:, self._upper],
                       X_next[:, self._lower] - m.x_lower[self._lower]])
        C_list, D_list, e_list = list(C), list(D), list(e)
        if terminal and self.terminal_polytope is not None:
            H, h = self.terminal_polytope
            C_list[-1] = np.vstack([C[-1], H @ A[-1] @ self._W_q_inv])
            D_list[-1] = np.vstack([D[-1], H @ B[-1] @ self._W_r_inv])
            e_list[-1] = np.concatenate([e[-1], self.alpha * h - H @ (X_ref[N] - x_bar)])
        problem = MPCProblem(
            transition_state_matrix=list(A_z), transition_input_matrix=list(B_z),
            ineq_state_matrix=C_list, ineq_input_matrix=D_list, ineq_vector=e_list,
            nb_timesteps=N, terminal_cost_weight=1.0, stage_state_cost_weight=1.0,
            stage_input_cost_weight=1.0, initial_state=np.zeros(m.nx),
            goal_state=self._W_p @ (x_bar - X_ref[N]),
            target_states=(x_bar - X_ref[:N]) @ self._W_q.T,
            target_inputs=(u_bar - U_ref) @ self._W_r.T)
        plan = solve_mpc(problem, solver=self.solver)
        if plan.is_empty or plan.inputs is None or plan.states is None:
            return None
        Z = np.asarray(plan.states)
        dX = np.vstack([Z[:N] @ self._W_q_inv.T, self._W_p_inv @ Z[N]])
        dU = np.asarray(plan.inputs) @ self._W_r_inv.T
        return X_ref + dX, U_ref + dU


# -- closed loop -----------------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ClosedLoopRun:
    """A warm-started closed loop of a baseline on the RK4 plant.

    Attributes
    ----------
    states
        Plant states, shape (steps + 1, nx).
    inputs
        Applied inputs, shape (steps, nu).
    linearize_ms, solve_ms, total_ms
        Per-step wall times, shape (steps,), in milliseconds.
    iterations
        Per-step iterations, shape (steps,).
    success
        Per-step solver success, shape (steps,).
    slack
        Per-step terminal slack, shape (steps,).
    status
        Per-step solver status text, shape (steps,).
    """

    states: FloatArray
    inputs: FloatArray
    linearize_ms: FloatArray
    solve_ms: FloatArray
    total_ms: FloatArray
    iterations: np.ndarray
    success: np.ndarray
    slack: FloatArray
    status: np.ndarray


def closed_loop(controller: BaselineController, model: Model, x0: ArrayLike, theta: ArrayLike,
                *, steps: int, dt: float, reset: bool = True) -> ClosedLoopRun:
    """Run ``controller`` for ``steps`` samples on the undisturbed RK4 plant.

    Parameters
    ----------
    controller
        An :class:`IpoptNMPC` or :class:`QpmpcLTV` (anything with ``solve`` and ``reset``).
    model
        The plant model (the controller's own).
    x0
        Initial plant state, shape (nx,).
    theta
        Rendezvous point, shape (3,), in metres, held constant.
    steps
        Number of samples.
    dt
        Sampling period, in seconds.
    reset
        Whether to reset the controller first (the first step then cold-starts).
    """
    if reset:
        controller.reset()
    x = _vector("x0", x0, model.nx)
    X, U = [x], []
    fields: dict[str, list[float]] = {k: [] for k in
                                      ("linearize_ms", "solve_ms", "total_ms", "slack")}
    iterations, success, status = [], [], []
    for _ in range(steps):
        plan = controller.solve(x, theta)
        x = rk4_step(model, x, plan.first_input, dt)
        X.append(x)
        U.append(plan.first_input)
        for name, values in fields.items():
            values.append(float(getattr(plan, name)))
        iterations.append(plan.iterations)
        success.append(plan.success)
        status.append(plan.status)
    return ClosedLoopRun(states=np.array(X), inputs=np.array(U),
                         iterations=np.array(iterations), success=np.array(success),
                         status=np.array(status, dtype=str),
                         **{k: np.array(v) for k, v in fields.items()})
