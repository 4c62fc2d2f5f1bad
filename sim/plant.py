"""The true plant of an agent: its nonlinear model, zero-order-hold input, additive disturbance.

.. math::

    \\dot x_i(t) = f_i(x_i(t), u_i(t_k)) + w_i(t), \\quad t \\in [t_k, t_k + \\delta)

Two integrators:

``"rk4"`` (default)
    ``substeps`` classical RK4 steps of ``dt / substeps`` with the model's compiled right-hand
    side, the disturbance held over each substep: the project's one RK4
    (:func:`ltv_mpc.discretize.rk4_substeps`), so without disturbance the plant and the MPC's
    prediction model agree to the last bit. With ``substeps = 10`` a step costs about
    0.02-0.03 ms and agrees with ``solve_ivp`` to about 1e-7 m over a run (``nominal`` and
    ``wind`` inputs replayed, see docs/simulation.md).
``"solve_ivp"``
    :func:`scipy.integrate.solve_ivp` (DOP853, ``rtol = atol = 1e-10``), the disturbance
    evaluated at every stage; about a millisecond per step, so slower than the MPC step itself.
"""

from __future__ import annotations

import numpy as np

from ltv_mpc.discretize import rk4_substeps
from ltv_mpc.errors import SimulationError, bad_value
from ltv_mpc.models.base import FloatArray, Model
from sim.disturbances import AgentDisturbance

INTEGRATORS = ("rk4", "solve_ivp")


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
        W = (disturbance(t + h * np.arange(substeps))
             if disturbance is not None and disturbance.active else None)
        out = rk4_substeps(model, x, u, h, substeps, W)
    elif integrator == "solve_ivp":
        out = _solve_ivp_step(model, x, u, t, dt, disturbance)
    else:
        raise bad_value("integrator", integrator, f"one of {', '.join(INTEGRATORS)}")
    if not np.all(np.isfinite(out)):
        raise SimulationError(f"{model.kind}: non-finite state at t = {t + dt:.3f} s")
    return out


def _solve_ivp_step(model: Model, x: FloatArray, u: FloatArray, t: float, dt: float,
                    disturbance: AgentDisturbance | None) -> FloatArray:
    # imported here: scipy.integrate is the reference integrator only, and its import costs a
    # noticeable part of every command's start-up
    from scipy.integrate import solve_ivp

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
