"""The model protocol shared by every vehicle.

A model is a frozen dataclass of physical parameters with pure methods. Its equations are
written once, index by index, in two plain functions of the module that defines it:

``rhs(x, u, p, out)``
    writes ``f(x, u)`` into ``out``;
``jac(x, u, p, A, B)``
    writes ``df/dx`` into ``A`` and ``df/du`` into ``B``.

Written that way the same source runs compiled by numba on one state (the real-time loop) and
as plain numpy on a batch whose *last* axis is the batch (the vectorized API below), so the
equations exist in exactly one place.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ltv_mpc.errors import DimensionError, bad_value

FloatArray = NDArray[np.float64]
Kernel = Callable[..., None]


@dataclass(frozen=True, kw_only=True)
class NormConstraint:
    """A Euclidean-norm bound on a few state components.

    Parameters
    ----------
    indices
        State indices whose Euclidean norm is bounded, e.g. ``(3, 4, 5)`` for a velocity.
    bound
        Upper bound of the norm, in the unit of those states.
    name
        Human-readable name used in reports.
    """

    indices: tuple[int, ...]
    bound: float
    name: str

    def __post_init__(self) -> None:
        if not (np.isfinite(self.bound) and self.bound > 0):
            raise bad_value(f"{self.name}.bound", self.bound, "a positive finite number")


@dataclass(frozen=True, kw_only=True)
class Model:
    """Base of the vehicle models: ``xdot = f(x, u) + w``, ``y = C x``.

    Subclasses set the class attributes below and the parameter fields. ``kind`` names the
    vehicle; solver backends key their per-vehicle tuned settings on it
    (:func:`ltv_mpc.solvers.vehicle_settings`), so a subclass that keeps ``kind = "boat"`` also
    gets the boat's tuning, and a new kind gets the backend's generic defaults.
    """

    kind: ClassVar[str]
    #: ``"lander"`` (descends onto a platform) or ``"platform"`` (carries a deck).
    role: ClassVar[str]
    #: Human-readable name for plots and tables.
    label: ClassVar[str]
    #: State indices of the velocity on which a disturbance acceleration (m/s^2) acts,
    #: world-frame x, y (and z where the vehicle has it), in that order.
    disturbance_channels: ClassVar[tuple[int, ...]]
    #: State index of the heading (rad) that rotates a platform's deck; ``None`` for landers.
    heading_index: ClassVar[int | None] = None
    #: Backend settings tuned for this vehicle, ``{backend name: {setting: value}}``, applied
    #: over the backend's defaults and under the caller's settings.
    solver_settings: ClassVar[Mapping[str, Mapping[str, Any]]] = MappingProxyType({})
    state_names: ClassVar[tuple[str, ...]]
    input_names: ClassVar[tuple[str, ...]]
    rhs_kernel: ClassVar[Kernel]
    jac_kernel: ClassVar[Kernel]
    rhs_compiled: ClassVar[Any]
    jac_compiled: ClassVar[Any]

    # -- sizes -----------------------------------------------------------------------------
    @property
    def nx(self) -> int:
        """Number of states."""
        return len(self.state_names)

    @property
    def nu(self) -> int:
        """Number of inputs."""
        return len(self.input_names)

    @property
    def ny(self) -> int:
        """Number of outputs (always 3: a position in space)."""
        return 3

    # -- parameters and maps (overridden) ----------------------------------------------------
    def parameter_vector(self) -> FloatArray:
        """Parameters packed for the compiled kernels, shape (n_params,)."""
        raise NotImplementedError

    @property
    def C(self) -> FloatArray:
        """Output matrix, shape (3, nx): ``y = C x``."""
        raise NotImplementedError

    @property
    def H_x(self) -> FloatArray:
        """Steady-state map, shape (nx, 3): ``x_bar = H_x theta``."""
        raise NotImplementedError

    @property
    def H_u(self) -> FloatArray:
        """Steady-state map, shape (nu, 3): ``u_bar = H_u theta``."""
        raise NotImplementedError

    @property
    def x_lower(self) -> FloatArray:
        """Lower state bounds, shape (nx,); ``-inf`` where unbounded."""
        raise NotImplementedError

    @property
    def x_upper(self) -> FloatArray:
        """Upper state bounds, shape (nx,); ``+inf`` where unbounded."""
        raise NotImplementedError

    @property
    def u_lower(self) -> FloatArray:
        """Lower input bounds, shape (nu,)."""
        raise NotImplementedError

    @property
    def u_upper(self) -> FloatArray:
        """Upper input bounds, shape (nu,)."""
        raise NotImplementedError

    @property
    def norm_constraints(self) -> tuple[NormConstraint, ...]:
        """Euclidean-norm state constraints (exact cones for conic solvers)."""
        return ()

    # -- vectorized dynamics -------------------------------------------------------------------
    def f(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """Continuous-time dynamics ``f(x, u)``.

        Parameters
        ----------
        x
            States, shape (nx,) or (..., nx).
        u
            Inputs, shape (nu,) or (..., nu), broadcastable against ``x``.

        Returns
        -------
        ndarray
            ``xdot``, shape of the broadcast batch plus (nx,).
        """
        xb, ub, batch = self._batch(x, u)
        out = np.empty((self.nx, xb.shape[1]))
        type(self).rhs_kernel(xb, ub, self.parameter_vector(), out)
        return np.ascontiguousarray(out.T).reshape(*batch, self.nx)

    def jacobians(self, x: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Analytic Jacobians of :meth:`f`.

        Returns
        -------
        A : ndarray
            ``df/dx``, shape (..., nx, nx).
        B : ndarray
            ``df/du``, shape (..., nx, nu).
        """
        xb, ub, batch = self._batch(x, u)
        n = xb.shape[1]
        A = np.zeros((self.nx, self.nx, n))
        B = np.zeros((self.nx, self.nu, n))
        type(self).jac_kernel(xb, ub, self.parameter_vector(), A, B)
        A_out = np.moveaxis(A, -1, 0).reshape(*batch, self.nx, self.nx)
        B_out = np.moveaxis(B, -1, 0).reshape(*batch, self.nx, self.nu)
        return A_out, B_out

    def output(self, x: ArrayLike) -> FloatArray:
        """Output ``y = C x``, shape (..., 3)."""
        return np.asarray(x, dtype=float) @ self.C.T

    def steady_state(self, theta: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Steady state ``(x_bar, u_bar) = (H_x theta, H_u theta)`` for a rendezvous point."""
        th = np.asarray(theta, dtype=float)
        if th.shape != (3,):
            raise DimensionError(f"theta: got shape {th.shape}, expected (3,)")
        return self.H_x @ th, self.H_u @ th

    def _batch(self, x: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray, tuple[int, ...]]:
        xa = np.asarray(x, dtype=float)
        ua = np.asarray(u, dtype=float)
        if xa.shape[-1:] != (self.nx,):
            raise DimensionError(f"x: got shape {xa.shape}, expected (..., {self.nx})")
        if ua.shape[-1:] != (self.nu,):
            raise DimensionError(f"u: got shape {ua.shape}, expected (..., {self.nu})")
        batch = np.broadcast_shapes(xa.shape[:-1], ua.shape[:-1])
        xb = np.broadcast_to(xa, (*batch, self.nx)).reshape(-1, self.nx).T
        ub = np.broadcast_to(ua, (*batch, self.nu)).reshape(-1, self.nu).T
        return xb, ub, batch
