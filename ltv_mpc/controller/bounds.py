"""State bounds on the plant: the check of the first planned step and its correction.

The plant sees only the first input ``u_0`` of a plan. :class:`FirstStep` integrates the flow
over two periods from the measured state under ``u_0, u_1`` (RK4 in :data:`CHECK_SUBSTEPS`
substeps, the plant's own integration when undisturbed) and checks both successors against
every state bound of the step (the boxes, the model's norm constraints exactly, a per-step
bound of :meth:`ltv_mpc.MPC.solve`). If the solver's tolerance, the linearization or the QP's
inner polygon left one outside, ``(u_0, u_1)`` move by least-norm Gauss-Newton steps within
the input box (an input pushed through its bound is held on it while the others move) until
the violated rows are back inside (on the QP's bounds, tightened or not), and ``u_0`` is
applied: the next state meets the bounds whatever the solver's accuracy, and some input
keeps the one after it inside too, which one successor would not ensure for a bound the
input reaches only through another state (the speed, through the tilt). From a state that no
input can bring back (after a gust) the steps go as far towards the bounds as the input box
lets them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numba import njit
from numpy.typing import NDArray

from ltv_mpc.discretize import kernels
from ltv_mpc.models.base import FloatArray, Model

#: RK4 substeps of the check of the first step (the plant's default, :func:`sim.plant`).
CHECK_SUBSTEPS = 10

#: Accepted excess of the successor over a bound before the input is corrected (absolute, in
#: the bound's unit): well inside the 1e-5 the plant must meet, above rounding.
CHECK_TOLERANCE = 1e-7

#: A successor that the model's own prediction (one RK4 step per period) puts further than
#: this inside every bound (in each bound's unit) is not checked on the finer flow: the two
#: differ by at most 3.5e-4 on the paper's vehicles, sampled over their whole state boxes.
SCREEN_MARGIN = 1e-2

#: Successors checked: the first two, so that a bound of relative degree 2 (the speed, which
#: the input reaches through the tilt) cannot become out of reach of the next input.
LOOKAHEAD = 2

#: Gauss-Newton steps of the correction at most.
MAX_CORRECTIONS = 6

#: Relative step of the finite differences of the flow with respect to the input.
_FD_STEP = 1e-7


@njit(cache=True)
def violations_into(x: Any, index: Any, lower: Any, upper: Any, norm_index: Any,
                    norm_size: Any, norm_bound: Any, tolerance: float, g: Any, G: Any) -> int:
    """The rows of ``x`` beyond its bounds by more than ``tolerance``: their excesses into
    ``g`` and gradients into the rows of ``G``; returns their number.

    Boxes ``lower <= x[index] <= upper`` (infinite sides never count) and norms
    ``||x[norm_index[c, :norm_size[c]]]|| <= norm_bound[c]``.
    """
    nx = x.shape[0]
    count = 0
    for b in range(index.shape[0]):
        v = x[index[b]]
        for side in range(2):
            excess = v - upper[b] if side == 0 else lower[b] - v
            if excess > tolerance:
                g[count] = excess
                for j in range(nx):
                    G[count, j] = 0.0
                G[count, index[b]] = 1.0 if side == 0 else -1.0
                count += 1
    for c in range(norm_index.shape[0]):
        s = 0.0
        for j in range(norm_size[c]):
            s += x[norm_index[c, j]] ** 2
        norm = np.sqrt(s)
        if norm - norm_bound[c] > tolerance:
            g[count] = norm - norm_bound[c]
            for j in range(nx):
                G[count, j] = 0.0
            for j in range(norm_size[c]):
                G[count, norm_index[c, j]] = x[norm_index[c, j]] / norm
            count += 1
    return count


class FirstStep:
    """Check and correction of a plan's first input against the state bounds of a step.

    Parameters
    ----------
    model
        The vehicle model (its input box, its norm constraints and its compiled flow).
    index
        The state components with box bounds, shape (nb,) (``layout.xbox_index``).
    dt
        Sampling period, in seconds.
    margin
        The amount, in each bound's unit, by which the QP's bounds are tightened
        (``margin(bound) -> float``); the correction aims at the tightened bounds.
    """

    def __init__(self, model: Model, index: NDArray[np.int64], dt: float,
                 margin: Callable[[float], float]) -> None:
        self.model = model
        self.index = np.ascontiguousarray(index, dtype=np.int64)
        norms = model.norm_constraints
        width = max([len(c.indices) for c in norms], default=1)
        self._norm_index = np.zeros((len(norms), width), dtype=np.int64)
        for c, con in enumerate(norms):
            self._norm_index[c, :len(con.indices)] = con.indices
        self._norm_size = np.array([len(c.indices) for c in norms], dtype=np.int64)
        self.norm_bound = np.array([c.bound for c in norms], dtype=float)
        self.norm_aim = np.array([c.bound - margin(c.bound) for c in norms], dtype=float)
        self._margin = margin
        self._flow = kernels(type(model)).rk4_substeps
        self._p = model.parameter_vector()
        self._h = float(dt) / CHECK_SUBSTEPS
        self._W = np.zeros((CHECK_SUBSTEPS, model.nx))
        rows = 2 * self.index.size + len(norms)
        self._g = np.zeros(rows)
        self._G = np.zeros((rows, model.nx))
        self.x1 = np.zeros(model.nx)  # scratch of the set-up's compile call
        self._u_lower, self._u_upper = model.u_lower, model.u_upper
        self.corrections = 0
        # compile (or load) now, not in the first step
        self.successor(np.zeros(model.nx), np.clip(np.zeros(model.nu), self._u_lower,
                                                   self._u_upper), self.x1)
        violations_into(self.x1, self.index, np.zeros(self.index.size),
                        np.zeros(self.index.size), self._norm_index, self._norm_size,
                        self.norm_bound, CHECK_TOLERANCE, self._g, self._G)

    def successor(self, x0: FloatArray, u: FloatArray, out: FloatArray) -> FloatArray:
        """The state one period after ``x0`` under ``u`` (undisturbed), into ``out``."""
        self._flow(x0, u, self._W, False, self._p, self._h, out)
        return out

    def aim(self, lower: FloatArray, upper: FloatArray) -> tuple[FloatArray, FloatArray]:
        """The tightened boxes (each finite side moved inwards by the margin)."""
        lo = np.array([v + self._margin(v) if np.isfinite(v) else v for v in lower])
        hi = np.array([v - self._margin(v) if np.isfinite(v) else v for v in upper])
        return lo, hi

    def outside(self, x: FloatArray, box: tuple[FloatArray, FloatArray]) -> bool:
        """Whether ``x`` (contiguous, shape (nx,)) breaks a bound (``box`` as in
        :meth:`correct`, the model's norms) by more than :data:`CHECK_TOLERANCE`."""
        return bool(violations_into(x, self.index, box[0], box[1], self._norm_index,
                                    self._norm_size, self.norm_bound, CHECK_TOLERANCE, self._g,
                                    self._G))

    def correct(self, x0: FloatArray, inputs: FloatArray, predicted: FloatArray,
                box: tuple[FloatArray, FloatArray],
                aim: tuple[FloatArray, FloatArray]) -> FloatArray | None:
        """The corrected first input, shape (nu,), or ``None`` if ``u_0`` needs none.

        ``inputs`` are the plan's first inputs ``u_0, u_1`` (shape (2, nu), or (1, nu) for a
        horizon of one step) and ``predicted`` the model's successors under them (the plan's
        nominal ``x_1, x_2``, same number of rows); ``box`` are the true bounds of the
        components :attr:`index` (shape (nb,) each), ``aim`` the tightened ones the
        correction steers to.

        Both successors are checked: a bound whose component the input reaches only through
        another state (the speed through the tilt: relative degree 2) may be out of reach of
        every ``u_1`` once ``x_1`` is close to it. The Gauss-Newton steps move ``(u_0, u_1)``
        together, so that after ``u_0`` some input still keeps the next successor inside.
        """
        depth = min(len(inputs), len(predicted), LOOKAHEAD)
        lower, upper, norms, g, G = box[0], box[1], self.norm_bound, self._g, self._G
        if not violations_into(predicted[0], self.index, lower, upper, self._norm_index,
                               self._norm_size, norms, -SCREEN_MARGIN, g, G) and (
                depth < 2 or not violations_into(predicted[1], self.index, lower, upper,
                                                 self._norm_index, self._norm_size, norms,
                                                 -SCREEN_MARGIN, g, G)):
            return None  # the prediction is well inside every bound
        U = np.array(inputs[:depth], dtype=float)
        X = self._rollout(x0, U)
        if not any(self.outside(X[k], box) for k in range(depth)):
            return None
        for _ in range(MAX_CORRECTIONS):
            g, J = self._violations(x0, U, X, aim)
            if g.size == 0:
                break
            moved = self._bounded_step(U, J, g)
            if np.array_equal(moved, U):
                break  # the input box stops it: as far as the inputs allow
            U = moved
            X = self._rollout(x0, U)
        self.corrections += 1
        return U[0].copy()

    def _bounded_step(self, U: FloatArray, J: FloatArray, g: FloatArray) -> FloatArray:
        """``U`` moved by the least-norm solution of ``J step = -g`` within the input box: an
        input the step would push through its bound is held on it and the others solve again,
        so that one saturated input does not stop the rest."""
        lower = np.broadcast_to(self._u_lower, U.shape).ravel()
        upper = np.broadcast_to(self._u_upper, U.shape).ravel()
        u = U.ravel()
        target = u.copy()
        free = np.ones(u.size, dtype=bool)
        for _ in range(u.size):
            held = ~free  # the held inputs' moves are part of what the free ones solve for
            r = g + 1e-12 + J[:, held] @ (target[held] - u[held])
            target[free] = u[free] + np.linalg.lstsq(J[:, free], -r, rcond=None)[0]
            out = free & ((target < lower) | (target > upper))
            target = np.clip(target, lower, upper)
            free &= ~out
            if not out.any() or not free.any():
                break
        return target.reshape(U.shape)

    def _rollout(self, x0: FloatArray, U: FloatArray) -> FloatArray:
        """The successors under the rows of ``U``, shape (len(U), nx)."""
        X = np.empty((U.shape[0], x0.size))
        x = x0
        for k in range(U.shape[0]):
            x = self.successor(x, np.ascontiguousarray(U[k]), X[k])
        return X

    def _violations(self, x0: FloatArray, U: FloatArray, X: FloatArray,
                    aim: tuple[FloatArray, FloatArray]) -> tuple[FloatArray, FloatArray]:
        """The excesses of the successors over the tightened bounds, shape (r,), and their
        Jacobian with respect to the stacked inputs, shape (r, U.size)."""
        rows, jacobians = [], []
        D: FloatArray | None = None
        for k in range(U.shape[0]):
            count = violations_into(X[k], self.index, aim[0], aim[1], self._norm_index,
                                    self._norm_size, self.norm_aim, 0.0, self._g, self._G)
            if count:
                D = self._sensitivities(x0, U, X) if D is None else D
                rows.append(self._g[:count].copy())
                jacobians.append(self._G[:count] @ D[k])
        if not rows:
            return np.zeros(0), np.zeros((0, U.size))
        return np.concatenate(rows), np.concatenate(jacobians)

    def _sensitivities(self, x0: FloatArray, U: FloatArray, X: FloatArray) -> FloatArray:
        """``d x_{k+1} / d (u_0, .., u_{depth-1})`` by forward differences of the flow, shape
        (depth, nx, depth nu)."""
        depth, nu = U.shape
        D = np.zeros((depth, x0.size, U.size))
        out = np.empty(x0.size)
        for j in range(U.size):
            k0, i = divmod(j, nu)
            V = U.copy()
            du = _FD_STEP * max(1.0, abs(V[k0, i]))
            V[k0, i] += du
            x = x0 if k0 == 0 else X[k0 - 1]
            for k in range(k0, depth):
                x = self.successor(x, np.ascontiguousarray(V[k]), out).copy()
                D[k, :, j] = (x - X[k]) / du
        return D
