"""Planar boat (unmanned surface vehicle) with body-frame forces and world-frame velocity.

State ``x = [px, py, psi, vx, vy, omega]`` (m, m, rad, m/s, m/s, rad/s), input
``u = [tau_x, tau_y, tau_omega]`` (body-frame forces per unit mass in m/s^2, angular
acceleration in rad/s^2):

.. math::

    \\dot p_x = v_x,\\ \\dot p_y = v_y,\\ \\dot\\psi = \\omega,\\
    \\dot v_x = \\cos\\psi\\,\\tau_x - \\sin\\psi\\,\\tau_y - d v_x,\\
    \\dot v_y = \\sin\\psi\\,\\tau_x + \\cos\\psi\\,\\tau_y - d v_y,\\
    \\dot\\omega = \\tau_\\omega - d_\\omega \\omega.

The paper leaves damping and force limits open. We take ``d = d_omega = 0.1 1/s`` (a lightly
damped hull: a time constant of 10 s, so the vehicle coasts, as boats do) and
``|tau_x| <= 2 m/s^2``, ``|tau_y| <= 1 m/s^2`` (a surge thruster twice as strong as the
bow/side thrusters, typical of small USVs; with ``d = 0.1`` the surge force alone could reach
20 m/s, above the 15 m/s speed bound, so the speed bound is the one that limits top speed).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np

from ltv_mpc.errors import check_fields
from ltv_mpc.models.base import FloatArray, Model, NormConstraint


def boat_rhs(x: Any, u: Any, p: Any, out: Any) -> None:
    """Write ``f(x, u)`` of the boat into ``out``; ``p = [d, d_omega]``."""
    d, d_omega = p[0], p[1]
    c = np.cos(x[2])
    s = np.sin(x[2])
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = c * u[0] - s * u[1] - d * x[3]
    out[4] = s * u[0] + c * u[1] - d * x[4]
    out[5] = u[2] - d_omega * x[5]


def boat_jac(x: Any, u: Any, p: Any, A: Any, B: Any) -> None:
    """Write the analytic Jacobians of :func:`boat_rhs` into zeroed ``A`` and ``B``."""
    d, d_omega = p[0], p[1]
    c = np.cos(x[2])
    s = np.sin(x[2])
    A[0, 3] = 1.0
    A[1, 4] = 1.0
    A[2, 5] = 1.0
    A[3, 2] = -s * u[0] - c * u[1]
    A[3, 3] = -d
    A[4, 2] = c * u[0] - s * u[1]
    A[4, 4] = -d
    A[5, 5] = -d_omega
    B[3, 0] = c
    B[3, 1] = -s
    B[4, 0] = s
    B[4, 1] = c
    B[5, 2] = 1.0


@dataclass(frozen=True, kw_only=True)
class Boat(Model):
    """Boat parameters and constraints.

    Parameters
    ----------
    d
        Linear damping of the translational velocity, 1/s.
    d_omega
        Linear damping of the yaw rate, 1/s.
    v_max
        Bound on the speed ``||(vx, vy)||``, m/s.
    omega_max
        Bound on ``|omega|``, rad/s.
    tau_x_max, tau_y_max
        Bounds on the body-frame surge and sway forces per unit mass, m/s^2.
    tau_omega_max
        Bound on ``|tau_omega|``, rad/s^2.
    """

    kind: ClassVar[str] = "boat"
    role: ClassVar[str] = "platform"
    label: ClassVar[str] = "boat"
    disturbance_channels: ClassVar[tuple[int, ...]] = (3, 4)
    heading_index: ClassVar[int | None] = 2
    #: OSQP without Ruiz scaling on the boat's loops (docs/tuning.md).
    solver_settings: ClassVar[Mapping[str, Mapping[str, Any]]] = MappingProxyType(
        {"osqp": MappingProxyType({"scaling": 0}), "osqp_fresh": MappingProxyType({"scaling": 0}),
         "osqp_ipm": MappingProxyType({"scaling": 0})})
    state_names: ClassVar[tuple[str, ...]] = ("px", "py", "psi", "vx", "vy", "omega")
    input_names: ClassVar[tuple[str, ...]] = ("tau_x", "tau_y", "tau_omega")
    rhs_kernel = staticmethod(boat_rhs)
    jac_kernel = staticmethod(boat_jac)

    d: float = 0.1
    d_omega: float = 0.1
    v_max: float = 15.0
    omega_max: float = 0.5
    tau_x_max: float = 2.0
    tau_y_max: float = 1.0
    tau_omega_max: float = 0.5

    def __post_init__(self) -> None:
        check_fields(self, ("v_max", "omega_max", "tau_x_max", "tau_y_max", "tau_omega_max"),
                     "positive", prefix="Boat.")
        check_fields(self, ("d", "d_omega"), "nonnegative", prefix="Boat.")

    def parameter_vector(self) -> FloatArray:
        return np.array([self.d, self.d_omega])

    @property
    def C(self) -> FloatArray:
        C = np.zeros((3, 6))
        C[0, 0] = 1.0
        C[1, 1] = 1.0
        return C

    @property
    def H_x(self) -> FloatArray:
        H = np.zeros((6, 3))
        H[0, 0] = 1.0
        H[1, 1] = 1.0
        return H

    @property
    def H_u(self) -> FloatArray:
        return np.zeros((3, 3))

    @property
    def x_lower(self) -> FloatArray:
        return -self.x_upper

    @property
    def x_upper(self) -> FloatArray:
        inf = np.inf
        return np.array([inf, inf, inf, inf, inf, self.omega_max])

    @property
    def u_lower(self) -> FloatArray:
        return -self.u_upper

    @property
    def u_upper(self) -> FloatArray:
        return np.array([self.tau_x_max, self.tau_y_max, self.tau_omega_max])

    @property
    def norm_constraints(self) -> tuple[NormConstraint, ...]:
        return (NormConstraint(indices=(3, 4), bound=self.v_max, name="speed"),)
