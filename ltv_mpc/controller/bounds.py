"""State bounds on the plant: the check of the first planned step and its correction.

The plant sees only the first input ``u_0`` of a plan. :class:`FirstStep` integrates the flow
over one period from the measured state under ``u_0`` (RK4 in :data:`CHECK_SUBSTEPS` substeps,
the plant's own integration when undisturbed) and checks the successor against every state
bound of the step (the boxes, the model's norm constraints exactly, a per-step bound of
:meth:`ltv_mpc.MPC.solve`). If the solver's tolerance, the linearization or the QP's inner
polygon left it outside, ``u_0`` moves by least-norm Gauss-Newton steps within the input box
(:func:`bounded_step`: an input that a step would push through its bound is held on it while
the others move on), until the violated rows are back inside (on the QP's bounds,
tightened or not): the next state then meets the bounds whatever the solver's accuracy. From
a state that no input can bring back within one step (after a gust) the steps go as far
towards the bounds as the input box lets them.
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

#: Gauss-Newton steps of the correction at most.
MAX_CORRECTIONS = 6

#: Relative step of the finite differences of the flow with respect to the input.
_FD_STEP = 1e-7

#: Added to each excess that a Gauss-Newton step removes (in the bound's unit), so that the
#: step lands a rounding error inside the bound rather than on it.
_OVERSHOOT = 1e-12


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
        self.x1 = np.zeros(model.nx)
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

    def correct(self, x0: FloatArray, u0: FloatArray, predicted: FloatArray,
                box: tuple[FloatArray, FloatArray],
                aim: tuple[FloatArray, FloatArray]) -> FloatArray | None:
        """The corrected first input, shape (nu,), or ``None`` if ``u0`` needs none.

        ``predicted`` is the model's successor of ``x0`` under ``u0`` (the plan's nominal
        ``x_1``); ``box`` are the true bounds of the components :attr:`index` (shape (nb,)
        each), ``aim`` the tightened ones the correction steers to.
        """
        x1, g, G = self.x1, self._g, self._G
        if not violations_into(predicted, self.index, box[0], box[1], self._norm_index,
                               self._norm_size, self.norm_bound, -SCREEN_MARGIN, g, G):
            return None  # well inside every bound
        u = np.ascontiguousarray(u0, dtype=float)
        self.successor(x0, u, x1)
        if not violations_into(x1, self.index, box[0], box[1], self._norm_index,
                               self._norm_size, self.norm_bound, CHECK_TOLERANCE, g, G):
            return None
        u = u.copy()
        for _ in range(MAX_CORRECTIONS):
            count = violations_into(x1, self.index, aim[0], aim[1], self._norm_index,
                                    self._norm_size, self.norm_aim, 0.0, g, G)
            if count == 0:
                break
            J = G[:count] @ self._jacobian(x0, u, x1)
            moved = bounded_step(u, J, g[:count] + _OVERSHOOT, self._u_lower, self._u_upper)
            if np.array_equal(moved, u):
                break  # the input box stops it: as far as the inputs allow
            u = moved
            self.successor(x0, u, x1)
        self.corrections += 1
        return u

    def _jacobian(self, x0: FloatArray, u: FloatArray, x1: FloatArray) -> FloatArray:
        """Forward differences of the flow with respect to the input, shape (nx, nu)."""
        nu = u.size
        J = np.empty((x1.size, nu))
        out = np.empty(x1.size)
        for j in range(nu):
            du = _FD_STEP * max(1.0, abs(u[j]))
            v = u.copy()
            v[j] += du
            J[:, j] = (self.successor(x0, v, out) - x1) / du
        return J


def bounded_step(u: FloatArray, J: FloatArray, g: FloatArray, lower: FloatArray,
                 upper: FloatArray) -> FloatArray:
    """``u`` moved towards ``J (u' - u) = -g`` within the box ``lower <= u' <= upper``.

    A greedy active-set step, not an exact bounded least-squares solve: the least-norm step of
    the free inputs is taken; every input it pushes through a bound is held on that bound, and
    the others solve again for what is left, until none crosses (at most ``u.size`` rounds; a
    held input is never released). With one input saturated, clipping the least-norm step
    would leave the rest where the saturated one was meant to take them. With several rows
    the greedy step solves them as equalities and may over-satisfy one at another's cost, so
    the clipped least-norm step is kept instead where its largest remaining excess (of the
    linear model ``g + J (u' - u)``) is smaller: the result is never worse than clipping.

    Parameters
    ----------
    u
        Inputs, shape (nu,).
    J
        Jacobian of the excesses with respect to the inputs, shape (r, nu).
    g
        The excesses to remove, shape (r,), in each bound's unit.
    lower, upper
        The input box, shape (nu,) each (infinite sides allowed).

    Returns
    -------
    ndarray
        The moved inputs, shape (nu,), inside the box.
    """
    step = np.linalg.lstsq(J, -g, rcond=None)[0]
    clipped = np.clip(u + step, lower, upper)
    target = clipped.copy()
    free = clipped == u + step  # the inputs the least-norm step leaves inside the box
    for _ in range(u.size):
        if free.all() or not free.any():
            break
        held = ~free
        rest = g + J[:, held] @ (target[held] - u[held])  # what the free inputs still owe
        target[free] = u[free] + np.linalg.lstsq(J[:, free], -rest, rcond=None)[0]
        out = free & ((target < lower) | (target > upper))
        target = np.clip(target, lower, upper)
        free &= ~out
        if not out.any():
            break

    def worst(v: FloatArray) -> float:
        return float(np.max(g + J @ (v - u), initial=-np.inf))

    return clipped if worst(clipped) < worst(target) else target
