"""Quadcopter with first-order attitude loop (the paper's section 5, Kamel et al. 2017).

State ``x = [px, py, pz, vx, vy, vz, phi, theta, psi]`` (m, m/s, rad), input
``u = [a_z, phi_cmd, theta_cmd, psidot_cmd]`` (m/s^2, rad, rad, rad/s).

.. math::

    \\dot p = v, \\quad
    \\dot v_x = (\\cos\\phi\\sin\\theta\\cos\\psi + \\sin\\phi\\sin\\psi) T - d_x v_x, \\quad
    \\dot v_y = (\\cos\\phi\\sin\\theta\\sin\\psi - \\sin\\phi\\cos\\psi) T - d_y v_y,

    \\dot v_z = a_z, \\quad
    \\dot\\phi = (k_\\phi \\phi_{cmd} - \\phi)/\\tau_\\phi, \\quad
    \\dot\\theta = (k_\\theta \\theta_{cmd} - \\theta)/\\tau_\\theta, \\quad
    \\dot\\psi = \\dot\\psi_{cmd},

with the thrust per unit mass :math:`T = (g + a_z)/(\\cos\\phi\\cos\\theta)`. Using it, the
horizontal accelerations simplify to :math:`(g + a_z)(\\tan\\theta\\cos\\psi +
\\tan\\phi\\sec\\theta\\sin\\psi)` and :math:`(g + a_z)(\\tan\\theta\\sin\\psi -
\\tan\\phi\\sec\\theta\\cos\\psi)`, which is the form coded below.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ltv_mpc.errors import bad_value, check_fields
from ltv_mpc.models.base import FloatArray, Model, NormConstraint


def quadcopter_rhs(x: Any, u: Any, p: Any, out: Any) -> None:
    """Write ``f(x, u)`` of the quadcopter into ``out`` (one state, or a batch on the last axis).

    ``p = [g, tau_phi, k_phi, tau_theta, k_theta, dx, dy]``.
    """
    g, tau_phi, k_phi, tau_theta, k_theta, dx, dy = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    G = g + u[0]
    t_ph = np.tan(x[6])
    t_th = np.tan(x[7])
    sec_th = 1.0 / np.cos(x[7])
    c_ps = np.cos(x[8])
    s_ps = np.sin(x[8])
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    out[3] = G * (t_th * c_ps + t_ph * sec_th * s_ps) - dx * x[3]
    out[4] = G * (t_th * s_ps - t_ph * sec_th * c_ps) - dy * x[4]
    out[5] = u[0]
    out[6] = (k_phi * u[1] - x[6]) / tau_phi
    out[7] = (k_theta * u[2] - x[7]) / tau_theta
    out[8] = u[3]


def quadcopter_jac(x: Any, u: Any, p: Any, A: Any, B: Any) -> None:
    """Write the analytic Jacobians of :func:`quadcopter_rhs` into ``A`` and ``B``.

    Only non-zero entries are written: the caller passes zeroed arrays.
    """
    g, tau_phi, k_phi, tau_theta, k_theta, dx, dy = p[0], p[1], p[2], p[3], p[4], p[5], p[6]
    G = g + u[0]
    t_ph = np.tan(x[6])
    t_th = np.tan(x[7])
    sec_th = 1.0 / np.cos(x[7])
    sec2_ph = 1.0 + t_ph * t_ph
    sec2_th = 1.0 + t_th * t_th
    c_ps = np.cos(x[8])
    s_ps = np.sin(x[8])
    ax = t_th * c_ps + t_ph * sec_th * s_ps
    ay = t_th * s_ps - t_ph * sec_th * c_ps
    A[0, 3] = 1.0
    A[1, 4] = 1.0
    A[2, 5] = 1.0
    A[3, 3] = -dx
    A[3, 6] = G * sec2_ph * sec_th * s_ps
    A[3, 7] = G * (sec2_th * c_ps + t_ph * sec_th * t_th * s_ps)
    A[3, 8] = -G * ay
    A[4, 4] = -dy
    A[4, 6] = -G * sec2_ph * sec_th * c_ps
    A[4, 7] = G * (sec2_th * s_ps - t_ph * sec_th * t_th * c_ps)
    A[4, 8] = G * ax
    A[6, 6] = -1.0 / tau_phi
    A[7, 7] = -1.0 / tau_theta
    B[3, 0] = ax
    B[4, 0] = ay
    B[5, 0] = 1.0
    B[6, 1] = k_phi / tau_phi
    B[7, 2] = k_theta / tau_theta
    B[8, 3] = 1.0


@dataclass(frozen=True, kw_only=True)
class Quadcopter(Model):
    """Quadcopter parameters and constraints.

    Parameters
    ----------
    g
        Gravitational acceleration, m/s^2.
    tau_phi, tau_theta
        Time constants of the roll and pitch loops, s.
    k_phi, k_theta
        Static gains of the roll and pitch loops, dimensionless.
    dx, dy
        Linear drag per unit mass in x and y, 1/s.
    v_max
        Bound on the speed ``||v||``, m/s.
    vz_max
        Bound on the vertical speed ``|v_z|``, m/s.
    tilt_max
        Bound on ``|phi|`` and ``|theta|``, rad.
    az_max
        Bound on the vertical acceleration command ``|a_z|``, m/s^2.
    tilt_cmd_max
        Bound on ``|phi_cmd|`` and ``|theta_cmd|``, rad.
    yaw_rate_max
        Bound on ``|psidot_cmd|``, rad/s.
    """

    kind: ClassVar[str] = "quadcopter"
    role: ClassVar[str] = "lander"
    label: ClassVar[str] = "quadcopter"
    disturbance_channels: ClassVar[tuple[int, ...]] = (3, 4, 5)
    state_names: ClassVar[tuple[str, ...]] = (
        "px", "py", "pz", "vx", "vy", "vz", "phi", "theta", "psi",
    )
    input_names: ClassVar[tuple[str, ...]] = ("a_z", "phi_cmd", "theta_cmd", "psidot_cmd")
    rhs_kernel = staticmethod(quadcopter_rhs)
    jac_kernel = staticmethod(quadcopter_jac)

    g: float = 9.81
    tau_phi: float = 0.257
    k_phi: float = 0.75
    tau_theta: float = 0.259
    k_theta: float = 0.78
    dx: float = 0.1
    dy: float = 0.1
    v_max: float = 17.0
    vz_max: float = 4.0
    tilt_max: float = 0.5
    az_max: float = 2.0
    tilt_cmd_max: float = 0.5
    yaw_rate_max: float = float(np.pi / 2)

    def __post_init__(self) -> None:
        check_fields(self, ("g", "tau_phi", "k_phi", "tau_theta", "k_theta", "v_max", "vz_max",
                            "tilt_max", "az_max", "tilt_cmd_max", "yaw_rate_max"),
                     "positive", prefix="Quadcopter.")
        check_fields(self, ("dx", "dy"), "nonnegative", prefix="Quadcopter.")
        if self.tilt_max >= np.pi / 2:
            raise bad_value("Quadcopter.tilt_max", self.tilt_max, "a value below pi/2 rad")

    def parameter_vector(self) -> FloatArray:
        return np.array([self.g, self.tau_phi, self.k_phi, self.tau_theta, self.k_theta,
                         self.dx, self.dy])

    @property
    def C(self) -> FloatArray:
        C = np.zeros((3, 9))
        C[:, :3] = np.eye(3)
        return C

    @property
    def H_x(self) -> FloatArray:
        return self.C.T.copy()

    @property
    def H_u(self) -> FloatArray:
        return np.zeros((4, 3))

    @property
    def x_lower(self) -> FloatArray:
        return -self.x_upper

    @property
    def x_upper(self) -> FloatArray:
        inf = np.inf
        return np.array([inf, inf, inf, inf, inf, self.vz_max, self.tilt_max, self.tilt_max, inf])

    @property
    def u_lower(self) -> FloatArray:
        return -self.u_upper

    @property
    def u_upper(self) -> FloatArray:
        return np.array([self.az_max, self.tilt_cmd_max, self.tilt_cmd_max, self.yaw_rate_max])

    @property
    def norm_constraints(self) -> tuple[NormConstraint, ...]:
        return (NormConstraint(indices=(3, 4, 5), bound=self.v_max, name="speed"),)
