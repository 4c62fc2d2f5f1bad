"""The true plant of an agent: its nonlinear model, zero-order-hold input, additive disturbance.

.. math::

    \\dot x_i(t) = f_i(x_i(t), u_i(t_k)) + w_i(t), \\quad t \\in [t_k, t_k + \\delta)

Two integrators:

``"rk4"`` (default)
    ``substeps`` classical RK4 steps of ``dt / substeps`` with the model's compiled right-hand
    side, the disturbance held over each substep. With ``substeps = 10`` a step costs about
    0.02-0.03 ms and agrees with ``solve_ivp`` to about 1e-7 m over a run (``nominal`` and
    ``wind`` inputs replayed, see docs/simulation.md).
``"solve_ivp"``
    :func:`scipy.integrate.solve_ivp` (DOP853, ``rtol = atol = 1e-10``), the disturbance
    evaluated at every stage; about a millisecond per step, so slower than the MPC step itself.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit
from scipy.integrate import solve_ivp

from ltv_mpc.errors import SimulationError, bad_value
from ltv_mpc.models.base import FloatArray, Model
from sim.disturbances import AgentDisturbance

INTEGRATORS = ("rk4", "solve_ivp")


@njit(cache=False)
def _rk4_disturbed(rhs: Any, x0: Any, u: Any, W: Any, p: Any, h: float, out: Any) -> None:
    nx = x0.shape[0]
    x = x0.copy()
    k1 = np.empty(nx)
    k2 = np.empty(nx)
    k3 = np.empty(nx)
    k4 = np.empty(nx)
    for j in range(W.shape[0]):
        w = W[j]
        rhs(x, u, p, k1)
        k1 += w
        rhs(x + 0.5 * h * k1, u, p, k2)
        k2 += w
        rhs(x + 0.5 * h * k2, u, p, k3)
        k3 += w
        rhs(x + h * k3, u, p, k4)
        k4 += w
        x = x + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[:] = x


def plant_step(model: Model, x: FloatArray, u: FloatArray, t: float, dt: float,
               disturbance: AgentDisturbance | None = None, *, substeps: int = 10,
               integrator: str = "rk4") -> FloatArray:
    """Integrate the true plant over one sampling period under constant input ``u``.

    Parameters
    ----------
    model
        The vehicle model.
    x
        State at ``t``, shape (nx,).
    u
        Input held over ``[t, t + dt)``, shape (nu,).
    t
        Start time, in seconds (the disturbance depends on it).
    dt
        Sampling period, in seconds.
    disturbance
        Additive disturbance of the agent; ``None`` for none.
    substeps
        RK4 substeps per period (``integrator="rk4"``).
    integrator
        ``"rk4"`` or ``"solve_ivp"``.

    Returns
    -------
    ndarray
        State at ``t + dt``, shape (nx,).

    Raises
    ------
    SimulationError
        If the state becomes non-finite.
    """
    x = np.ascontiguousarray(x, dtype=float)
    u = np.ascontiguousarray(u, dtype=float)
    if integrator == "rk4":
        h = dt / substeps
        times = t + h * np.arange(substeps)
        W = (disturbance(times) if disturbance is not None and disturbance.active
             else np.zeros((substeps, model.nx)))
        out = np.empty(model.nx)
        _rk4_disturbed(type(model).rhs_compiled, x, u, np.ascontiguousarray(W),
                       model.parameter_vector(), float(h), out)
    elif integrator == "solve_ivp":
        out = _solve_ivp_step(model, x, u, t, dt, disturbance)
    else:
        raise bad_value("integrator", integrator, f"one of {', '.join(INTEGRATORS)}")
    if not np.all(np.isfinite(out)):
        raise SimulationError(f"{model.kind}: non-finite state at t = {t + dt:.3f} s")
    return out


def _solve_ivp_step(model: Model, x: FloatArray, u: FloatArray, t: float, dt: float,
                    disturbance: AgentDisturbance | None) -> FloatArray:
    def rhs(s: float, xs: FloatArray) -> FloatArray:
        xdot = model.f(xs, u)
        if disturbance is not None and disturbance.active:
            xdot = xdot + disturbance(np.array([s]))[0]
        return xdot

    # A disturbance window edge inside the step is integrated across; winds start on samples.
    sol = solve_ivp(rhs, (t, t + dt), x, method="DOP853", rtol=1e-10, atol=1e-10)
    if not sol.success:
        raise SimulationError(f"{model.kind}: solve_ivp failed at t = {t:.3f} s: {sol.message}")
    return np.asarray(sol.y[:, -1], dtype=float)
