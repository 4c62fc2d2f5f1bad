"""The vehicle base class: what a vehicle must define to plug into the MPC and the simulator.

A vehicle is a frozen, keyword-only dataclass of its physical parameters (the parameter
dataclass *is* the model) that subclasses :class:`Model` and defines:

* its names: ``kind``, ``label``, ``state_names``, ``input_names``;
* its ``role``: ``"lander"`` (descends onto a platform) or ``"platform"`` (carries a deck), its
  ``disturbance_channels`` and, for a platform, its ``heading_index``;
* its dynamics, written once, index by index, as two plain functions (usually of the module
  that defines the class, set with ``staticmethod``):

  ``rhs_kernel(x, u, p, out)``
      writes ``f(x, u)`` into ``out``;
  ``jac_kernel(x, u, p, A, B)``
      writes the analytic ``df/dx`` into ``A`` and ``df/du`` into ``B`` (zeroed by the caller:
      only non-zero entries need writing);

  where ``p = parameter_vector()``. Written that way the same source runs compiled by numba on
  one state (the real-time loop, :mod:`ltv_mpc.models.kernels` caches the machine code on disk)
  and as plain numpy on a batch whose *last* axis is the batch (:meth:`Model.f`,
  :meth:`Model.jacobians`), so the equations exist in exactly one place;
* its maps: the output matrix ``C`` (``y = C x``, a position in space) and the steady-state maps
  ``H_x``, ``H_u`` (``x_bar = H_x theta``, ``u_bar = H_u theta`` for a rendezvous point
  ``theta``);
* its bounds: boxes ``x_lower``, ``x_upper``, ``u_lower``, ``u_upper`` and, optionally,
  Euclidean-norm bounds ``norm_constraints``. Every instance's boxes are checked when it is
  created, after the class's own ``__post_init__`` (:func:`check_bounds`): finite input bounds
  with ``u_lower < u_upper``, state bounds with ``x_lower <= x_upper`` (``-inf``/``+inf`` where
  unbounded), so parameters that make an empty or degenerate box are a one-line
  :class:`~ltv_mpc.errors.ConfigError` naming the bound.

A subclass that misses one of the required members fails when the class is created, with a
one-line :class:`~ltv_mpc.errors.ConfigError` naming the member; an intermediate class that
leaves members to its own subclasses says so with ``class Base(Model, abstract=True)``.

A planar double integrator (a point mass pushed by two forces), complete::

    def rhs(x, u, p, out):
        out[0] = x[2]
        out[1] = x[3]
        out[2] = u[0]
        out[3] = u[1]

    def jac(x, u, p, A, B):
        A[0, 2] = A[1, 3] = 1.0
        B[2, 0] = B[3, 1] = 1.0

    @dataclass(frozen=True, kw_only=True)
    class PointMass(Model):
        kind = "point_mass"
        role = "platform"
        label = "point mass"
        state_names = ("px", "py", "vx", "vy")
        input_names = ("ax", "ay")
        disturbance_channels = (2, 3)
        rhs_kernel = staticmethod(rhs)
        jac_kernel = staticmethod(jac)
        a_max: float = 1.0  # a parameter, validated in __post_init__ as usual

        def parameter_vector(self): return np.zeros(0)
        C = property(lambda self: np.eye(3, 4) * [[1.0], [1.0], [0.0]])
        H_x = property(lambda self: np.eye(4, 3) * [1.0, 1.0, 0.0])
        H_u = property(lambda self: np.zeros((2, 3)))
        x_lower = property(lambda self: np.full(4, -np.inf))
        x_upper = property(lambda self: np.full(4, np.inf))
        u_lower = property(lambda self: np.full(2, -self.a_max))
        u_upper = property(lambda self: np.full(2, self.a_max))
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray

from ltv_mpc.errors import ConfigError, DimensionError, bad_value
from ltv_mpc.models.kernels import source_digest
from ltv_mpc.validation import real_array

FloatArray = NDArray[np.float64]
Kernel = Callable[..., None]

#: The roles a vehicle can play in a rendezvous.
ROLES = ("lander", "platform")

#: Class attributes every concrete vehicle sets, with what is expected of each.
REQUIRED_ATTRIBUTES: Mapping[str, str] = MappingProxyType({
    "kind": "a non-empty str naming the vehicle",
    "role": f"one of {', '.join(map(repr, ROLES))}",
    "label": "a non-empty str for plots and tables",
    "state_names": "a non-empty tuple of str",
    "input_names": "a non-empty tuple of str",
    "disturbance_channels": "a tuple of state indices",
    "rhs_kernel": "a function rhs(x, u, p, out) writing f(x, u) into out",
    "jac_kernel": "a function jac(x, u, p, A, B) writing df/dx, df/du into A, B",
})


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
class Model(ABC):
    """Base class of the vehicles: ``xdot = f(x, u) + w``, ``y = C x`` (the module doc lists
    what a subclass defines).

    ``kind`` names the vehicle. ``solver_settings`` holds backend settings tuned for it; a
    subclass inherits its parent's.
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
    #: The equations as plain functions (module doc); numpy runs them on batches.
    rhs_kernel: ClassVar[Kernel]
    jac_kernel: ClassVar[Kernel]
    #: The same functions as numba dispatchers, set at class creation (compiled on first call).
    rhs_compiled: ClassVar[Any]
    jac_compiled: ClassVar[Any]

    def __init_subclass__(cls, *, abstract: bool = False, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        own = cls.__dict__.get("__post_init__")
        if own is not None and not getattr(own, "_checks_bounds", False):
            cls.__post_init__ = _then_check_bounds(own)  # type: ignore[method-assign]
        if abstract:
            return
        _check_definition(cls)
        # the kernel cache's key reads the equations' source now, as this process runs it
        source_digest(cls.rhs_kernel)
        source_digest(cls.jac_kernel)
        # dispatchers are compiled lazily; the real-time kernels embed their own copy
        # (ltv_mpc.models.kernels), so these serve direct calls only
        if "rhs_compiled" not in cls.__dict__:
            cls.rhs_compiled = njit(cls.rhs_kernel)
        if "jac_compiled" not in cls.__dict__:
            cls.jac_compiled = njit(cls.jac_kernel)

    def __post_init__(self, *_: Any) -> None:
        """Check the boxes of the new instance (:func:`check_bounds`); a subclass's own
        ``__post_init__`` runs first, then this check."""
        check_bounds(self)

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
    @abstractmethod
    def parameter_vector(self) -> FloatArray:
        """Parameters packed for the compiled kernels, shape (n_params,): the ``p`` of
        ``rhs_kernel(x, u, p, out)``."""

    @property
    @abstractmethod
    def C(self) -> FloatArray:
        """Output matrix, shape (3, nx): ``y = C x``."""

    @property
    @abstractmethod
    def H_x(self) -> FloatArray:
        """Steady-state map, shape (nx, 3): ``x_bar = H_x theta``."""

    @property
    @abstractmethod
    def H_u(self) -> FloatArray:
        """Steady-state map, shape (nu, 3): ``u_bar = H_u theta``."""

    @property
    @abstractmethod
    def x_lower(self) -> FloatArray:
        """Lower state bounds, shape (nx,); ``-inf`` where unbounded."""

    @property
    @abstractmethod
    def x_upper(self) -> FloatArray:
        """Upper state bounds, shape (nx,); ``+inf`` where unbounded."""

    @property
    @abstractmethod
    def u_lower(self) -> FloatArray:
        """Lower input bounds, shape (nu,)."""

    @property
    @abstractmethod
    def u_upper(self) -> FloatArray:
        """Upper input bounds, shape (nu,)."""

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


def _check_definition(cls: type[Model]) -> None:
    """Raise a one-line :class:`ConfigError` naming the first missing or malformed member."""
    name = cls.__qualname__
    for member, expected in REQUIRED_ATTRIBUTES.items():
        if not hasattr(cls, member):
            raise ConfigError(f"{name}: missing required member {member!r}, expected {expected}")
    for member in sorted(_ABSTRACT_MEMBERS):
        attribute = getattr(cls, member, None)
        if attribute is None or getattr(attribute, "__isabstractmethod__", False):
            raise ConfigError(f"{name}: missing required member {member!r} "
                              f"(see Model.{member})")

    def bad(member: str, expected: str) -> ConfigError:
        return bad_value(f"{name}.{member}", getattr(cls, member), expected)

    for member in ("kind", "label"):
        if not (isinstance(getattr(cls, member), str) and getattr(cls, member)):
            raise bad(member, REQUIRED_ATTRIBUTES[member])
    if cls.role not in ROLES:
        raise bad("role", REQUIRED_ATTRIBUTES["role"])
    for member in ("state_names", "input_names"):
        names = getattr(cls, member)
        if not (isinstance(names, tuple) and names and all(isinstance(n, str) for n in names)
                and len(set(names)) == len(names)):
            raise bad(member, "a non-empty tuple of distinct str")
    nx = len(cls.state_names)
    index = f"a state index in 0..{nx - 1}"
    channels = cls.disturbance_channels
    if not (isinstance(channels, tuple) and all(_is_index(i, nx) for i in channels)):
        raise bad("disturbance_channels", f"a tuple of {index}")
    if cls.heading_index is not None and not _is_index(cls.heading_index, nx):
        raise bad("heading_index", f"None or {index}")
    for member in ("rhs_kernel", "jac_kernel"):
        if not callable(getattr(cls, member)):
            raise bad(member, REQUIRED_ATTRIBUTES[member])


def _then_check_bounds(post_init: Callable[..., None]) -> Callable[..., None]:
    """A subclass's ``__post_init__`` followed by :func:`check_bounds`."""

    def checked(self: Model, *args: Any) -> None:
        post_init(self, *args)
        check_bounds(self)

    checked._checks_bounds = True  # type: ignore[attr-defined]
    checked.__name__ = "__post_init__"
    checked.__doc__ = post_init.__doc__
    checked.__qualname__ = post_init.__qualname__
    return checked


def check_bounds(model: Model) -> None:
    """Check a vehicle's boxes: shapes, finite ``u_lower < u_upper``, ``x_lower <= x_upper``.

    Input bounds must be finite (the controller samples and scales within them) and leave a
    non-empty interior; a state bound may be ``-inf``/``+inf`` (unbounded) but not NaN, a lower
    bound not ``+inf`` and an upper bound not ``-inf``.

    Raises
    ------
    DimensionError
        If a box has the wrong shape.
    ConfigError
        Naming the first bad bound as ``Class.u_upper[j] (input name)``, its value and what
        was expected, e.g. ``Rover.u_upper[0] (ax): got 0.0, expected > u_lower[0] = 0.0``.
    """
    name = type(model).__qualname__
    boxes = {}
    for member, size in (("u_lower", model.nu), ("u_upper", model.nu),
                         ("x_lower", model.nx), ("x_upper", model.nx)):
        box = real_array(f"{name}.{member}", getattr(model, member))
        if box.shape != (size,):
            raise DimensionError(f"{name}.{member}: got shape {box.shape}, expected ({size},)")
        boxes[member] = box + 0.0  # -0.0 reads as 0

    def field(member: str, i: int, names: tuple[str, ...]) -> str:
        return f"{name}.{member}[{i}] ({names[i]})"

    lo, up = boxes["u_lower"], boxes["u_upper"]
    for j in range(model.nu):
        for member, value in (("u_lower", lo[j]), ("u_upper", up[j])):
            if not np.isfinite(value):
                raise bad_value(field(member, j, model.input_names), float(value),
                                "a finite number (input bounds are finite)")
        if not lo[j] < up[j]:
            raise bad_value(field("u_upper", j, model.input_names), float(up[j]),
                            f"> u_lower[{j}] = {float(lo[j])!r}")
    lo, up = boxes["x_lower"], boxes["x_upper"]
    for i in range(model.nx):
        for member, value, wrong in (("x_lower", lo[i], np.inf), ("x_upper", up[i], -np.inf)):
            if np.isnan(value) or value == wrong:
                raise bad_value(field(member, i, model.state_names), float(value),
                                f"a number or {-wrong:g} (unbounded)")
        if not lo[i] <= up[i]:
            raise bad_value(field("x_upper", i, model.state_names), float(up[i]),
                            f">= x_lower[{i}] = {float(lo[i])!r}")


def _is_index(i: object, n: int) -> bool:
    return isinstance(i, int) and not isinstance(i, bool) and 0 <= i < n


_ABSTRACT_MEMBERS = frozenset(Model.__abstractmethods__)
