"""Scenario dataclasses, their validation, and the documented limits.

Every check here runs for a scenario built in Python as for one read from TOML
(:mod:`sim.scenario.toml_io` adds the file-level limits and the key paths of the tables).
The limits bound the resources a run can take up front (steps, horizon, substeps, agents) and
refuse values that have no physical meaning; they are module constants so that the docs and the
tests quote the same numbers.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Mapping, Sequence
from dataclasses import InitVar, dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.errors import ConfigError
from ltv_mpc.models.base import FloatArray, Model
from ltv_mpc.models.boat import Boat
from ltv_mpc.models.quadcopter import Quadcopter
from ltv_mpc.models.registry import vehicle_class
from ltv_mpc.solvers import DEFAULT_SOLVER, known_backends
from sim.channel import NetworkConfig
from sim.faults import FaultConfig
from sim.landing import LandingConfig
from sim.rendezvous import ALPHA_POLICIES

MODES = ("sequential", "parallel")
TERMINALS = ("ellipsoid", "polytope", "none")
INTEGRATORS = ("rk4", "solve_ivp")
ROLES = ("lander", "platform")

# -- limits (docs/scenarios.md quotes these) ----------------------------------------------------
#: Largest scenario file, bytes (1 MiB; the built-ins are about 1 kB).
MAX_FILE_BYTES = 1 << 20
#: Most ``[[agent]]`` tables read (landers and platforms in all), and most ``[[pad]]`` tables.
MAX_AGENTS = 64
MAX_PADS = 64
#: Most sampling steps of a run, ``duration / dt``.
MAX_STEPS = 20_000
#: Fewest and most prediction steps, ``horizon / dt``.
MIN_HORIZON_STEPS, MAX_HORIZON_STEPS = 3, 200
#: Sampling period range, s.
MIN_DT, MAX_DT = 1e-3, 1.0
#: Most RK4 substeps per sampling period.
MAX_SUBSTEPS = 100
#: Largest theta step ``eta`` (m) and tolerance ``epsilon`` (m^2 and m).
MAX_ETA, MAX_EPSILON = 10.0, 10.0
#: Largest distance from the origin of a position or theta box edge, m (10 km).
MAX_DISTANCE = 1e4
#: Largest ``|yaw|``, rad (one turn either way).
MAX_YAW = 2 * math.pi
#: Range of every diagonal entry of Q and R, and their largest ratio (max / min over Q and R of
#: one agent), so that the Riccati equation of the terminal ingredients stays well conditioned.
MIN_WEIGHT, MAX_WEIGHT, MAX_WEIGHT_RATIO = 1e-3, 1e3, 1e4
#: Height range of the deck plane above the platform vehicle's surface z = 0, m.
MIN_PLATFORM_HEIGHT, MAX_PLATFORM_HEIGHT = 0.0, 100.0
#: Largest platform side, m.
MAX_PLATFORM_SIZE = 20.0
#: Largest touchdown tolerance above the platform, m.
MAX_LANDING_TOLERANCE = 1.0
#: Largest disturbance (norm of a wind acceleration or of a gust's std), m/s^2: about 2 g,
#: beyond what any vehicle here can reject (the quadcopter tilts by at most 0.5 rad).
MAX_ACCELERATION = 20.0
#: Most ``[[wind]]`` plus ``[[gust]]`` tables, and their longest summed gust time, s (each
#: gust's path is sampled every 10 ms).
MAX_WINDOWS, MAX_GUST_TIME = 100, 3600.0
#: Largest gust correlation time, s.
MAX_TAU = 1e4
#: Largest ``faults.every``, ``network.delay_steps`` and ``network.resend_after``.
MAX_COUNT = 1_000_000
#: Largest seed (TOML integers are 64-bit).
MAX_SEED = 2**63 - 1
#: Longest ``name`` and ``description``, characters.
MAX_NAME, MAX_DESCRIPTION = 100, 200
#: Largest ``|value|`` of a number in ``[agent.params]``.
MAX_PARAM = 1e6
#: Characters of an offending value quoted in an error message.
SHOWN_CHARS = 40

#: The paper's weights (section 5), by vehicle class; other vehicles default to identity.
PAPER_WEIGHTS: dict[type[Model], tuple[tuple[float, ...], tuple[float, ...]]] = {
    Quadcopter: ((30, 30, 6, 1, 1, 1, 1, 1, 1), (1, 1, 1, 1)),
    Boat: ((5, 5, 1, 1, 1, 1), (1, 1, 1)),
}
#: The paper's weights by built-in name (kept for notebooks; the simulator uses the classes).
DEFAULT_Q: dict[str, tuple[float, ...]] = {c.kind: w[0] for c, w in PAPER_WEIGHTS.items()}
DEFAULT_R: dict[str, tuple[float, ...]] = {c.kind: w[1] for c, w in PAPER_WEIGHTS.items()}


# -- messages -------------------------------------------------------------------------------------

def shown(value: Any) -> str:
    """A value as quoted in an error: its repr, cut to :data:`SHOWN_CHARS` characters."""
    if isinstance(value, tuple):
        value = list(value)
    try:
        text = repr(value)
    except (RecursionError, ValueError):  # a deeply nested list; an int past the digit limit
        text = f"<{type(value).__name__}>"
    if len(text) <= SHOWN_CHARS:
        return text
    size = (f" ({len(value)} characters)" if isinstance(value, str)
            else f" ({len(value)} items)" if isinstance(value, list | dict) and len(value) > 1
            else "")
    return text[:SHOWN_CHARS - 3] + "..." + size


def fail(key: str, value: Any, expected: str) -> ConfigError:
    """The one-line error ``key: got <value>, expected <expected>``, the value abbreviated."""
    return ConfigError(f"{key}: got {shown(value)}, expected {expected}")


def real(value: Any) -> float | None:
    """``value`` as a finite float, or ``None`` for anything else (booleans included)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        return None
    try:
        v = float(value)
    except OverflowError:
        return None
    return v if math.isfinite(v) else None


def number(key: str, value: Any, low: float, high: float, unit: str = "", *,
           open_low: bool = False) -> float:
    """Check that ``value`` is a finite number in ``[low, high]`` (``(low, high]``)."""
    v = real(value)
    if v is None or v > high or v < low or (open_low and v == low):
        bracket = "(" if open_low else "["
        raise fail(key, value, f"a number in {bracket}{low:g}, {high:g}]{unit}")
    return v


def integer(key: str, value: Any, low: int, high: int) -> int:
    """Check that ``value`` is an integer (not a boolean) in ``[low, high]``."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or not (
            low <= value <= high):
        raise fail(key, value, f"an integer in [{low}, {high:,}]")
    return int(value)


def vector(key: str, value: Any, size: int, bound: float, unit: str = "") -> tuple[float, ...]:
    """Check that ``value`` is ``size`` finite numbers of magnitude at most ``bound``."""
    try:
        items = list(value) if not isinstance(value, str | bytes) else None
    except TypeError:
        items = None
    values = None if items is None else [real(v) for v in items]
    if (values is None or len(values) != size
            or any(v is None or abs(v) > bound for v in values)):
        raise fail(key, value, f"{size} finite numbers of magnitude at most {bound:g}{unit}")
    return tuple(v for v in values if v is not None)


def steps_of(key: str, value: float, dt: float, what: str) -> int:
    """``value / dt`` as an integer, refusing a ``value`` that is not a multiple of ``dt``."""
    steps = value / dt
    n = round(steps)
    if n < 1 or abs(steps - n) > 1e-9 * max(steps, 1.0):
        raise fail(key, value, f"a positive multiple of dt = {dt:g} s ({what})")
    return n


# -- dataclasses ----------------------------------------------------------------------------------

@dataclass(frozen=True, kw_only=True)
class AgentSpec:
    """One agent of a scenario.

    Parameters
    ----------
    kind
        A registered vehicle name (``"quadcopter"``, ``"boat"``) or
        ``"package.module:ClassName"`` (see :func:`ltv_mpc.models.vehicle_class`); kept as
        written for output.
    position
        Initial output ``y_i(t0)``, metres.
    weight
        ``c_i`` of eq. 11.
    velocity
        Initial velocity (world x, y, z), m/s; set on the model's disturbance channels (its
        velocity states), so a component the vehicle does not have must be zero.
    yaw
        Initial heading, rad (the model's heading state).
    Q, R
        Diagonal weights; ``None`` for the paper's (identity for other vehicles).
    params
        Parameters of the vehicle's dataclass, e.g. ``{"v_max": 10.0}``; unknown keys and bad
        values are errors naming ``params.<key>``.
    name
        Unique name of the agent; ``None`` for its kind and its index among the agents of that
        kind (``quadcopter0``, ``boat1``), see :attr:`Scenario.names`.
    land_on
        A lander's platform: the ``name`` of a platform agent or of a ``[[pad]]``; ``None``
        when the scenario has exactly one of them. Not allowed on a platform.
    pad
        A lander's pad centre in its platform's body frame (x forward, y left, rotated by the
        platform's heading), m; a static pad has no heading.
    platform_size
        A platform's deck ``(lx, ly)`` in its body frame, m; ``None`` for the scenario's
        ``platform_size``. Not allowed on a lander.
    search_dirs
        Folders searched first for a ``"package.module:ClassName"`` kind (a scenario file's
        folder); not stored.

    Attributes
    ----------
    vehicle
        The resolved vehicle class.
    """

    kind: str
    position: tuple[float, float, float]
    weight: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    Q: tuple[float, ...] | None = None
    R: tuple[float, ...] | None = None
    params: Mapping[str, Any] = field(default_factory=dict)
    name: str | None = None
    land_on: str | None = None
    pad: tuple[float, float] = (0.0, 0.0)
    platform_size: float | tuple[float, float] | None = None
    search_dirs: InitVar[Sequence[str | Path]] = ()
    vehicle: type[Model] = field(init=False, repr=False, compare=False)

    def __post_init__(self, search_dirs: Sequence[str | Path]) -> None:
        if isinstance(self.kind, str) and len(self.kind) > MAX_NAME:
            raise fail("kind", self.kind, f"a vehicle name of at most {MAX_NAME} characters")
        cls = vehicle_class(self.kind, search_dirs)
        role = getattr(cls, "role", None)
        if role not in ROLES:
            raise fail("kind", self.kind, f"a vehicle whose role is one of {', '.join(ROLES)} "
                       f"(its class says {shown(role)})")
        object.__setattr__(self, "vehicle", cls)
        object.__setattr__(self, "params", _checked_params(cls, self.params))
        self.model()  # the vehicle's own validation, with the key path

    @property
    def Q_diagonal(self) -> tuple[float, ...]:
        """The stage state weight's diagonal (the paper's by default)."""
        return self.Q if self.Q is not None else _default_weights(self.vehicle)[0]

    @property
    def R_diagonal(self) -> tuple[float, ...]:
        """The stage input weight's diagonal (the paper's or identity by default)."""
        return self.R if self.R is not None else _default_weights(self.vehicle)[1]

    def model(self) -> Model:
        """A new instance of the vehicle with :attr:`params`.

        Raises
        ------
        ConfigError
            If the vehicle refuses the parameters (the message names ``params.<key>``).
        """
        try:
            return self.vehicle(**self.params)
        except (ValueError, TypeError) as exc:
            raise _param_error(self.vehicle, self.params, exc) from None


def _default_weights(cls: type[Model]) -> tuple[tuple[float, ...], tuple[float, ...]]:
    for base in cls.__mro__:
        if base in PAPER_WEIGHTS:
            return PAPER_WEIGHTS[base]
    nx, nu = len(cls.state_names), len(cls.input_names)
    return (1.0,) * nx, (1.0,) * nu


def _param_kinds(cls: type[Model]) -> dict[str, str]:
    """Settable parameters of a vehicle and their kind: float, int, bool or str."""
    kinds: dict[str, str] = {}
    if not dataclasses.is_dataclass(cls):
        return kinds
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        default = f.default
        if isinstance(default, bool):
            kinds[f.name] = "bool"
        elif isinstance(default, int):
            kinds[f.name] = "int"
        elif isinstance(default, float):
            kinds[f.name] = "float"
        elif isinstance(default, str):
            kinds[f.name] = "str"
        else:
            kinds[f.name] = str(f.type)
    return kinds


def _checked_params(cls: type[Model], params: Any) -> dict[str, Any]:
    if not isinstance(params, Mapping):
        raise fail("params", params, "a table of vehicle parameters")
    kinds = _param_kinds(cls)
    out: dict[str, Any] = {}
    for key, value in params.items():
        path = f"params.{key}" if isinstance(key, str) and key.isidentifier() else (
            f"params.{shown(key)}")
        if key not in kinds:
            raise ConfigError(f"{path}: unknown parameter of {cls.__name__}, expected one of "
                              f"{', '.join(sorted(kinds)) or '(none)'}")
        kind = kinds[key]
        if kind == "float":
            out[key] = number(path, value, -MAX_PARAM, MAX_PARAM)
        elif kind == "int":
            out[key] = integer(path, value, -int(MAX_PARAM), int(MAX_PARAM))
        elif kind == "bool":
            if not isinstance(value, bool):
                raise fail(path, value, "true or false")
            out[key] = value
        elif kind == "str":
            if not isinstance(value, str) or len(value) > MAX_NAME:
                raise fail(path, value, f"a string of at most {MAX_NAME} characters")
            out[key] = value
        else:
            raise fail(path, value, f"a number, integer, boolean or string parameter "
                       f"({cls.__name__}.{key} is {kind}, not settable from a scenario)")
    return out


def _param_error(cls: type[Model], params: Mapping[str, Any], exc: Exception) -> ConfigError:
    """A vehicle's own error on its parameters, re-addressed to ``params.<key>``."""
    text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    for key in params:
        for prefix in (*(f"{base.__name__}.{key}:" for base in cls.__mro__), f"{key}:"):
            if text.startswith(prefix):
                return ConfigError(f"params.{key}:{text[len(prefix):]}")
    if isinstance(exc, ConfigError) and text.startswith(f"{cls.__qualname__}."):
        # a member of the vehicle, e.g. a box its parameters make empty (check_bounds)
        given = ", ".join(f"{key} = {shown(value)}" for key, value in params.items())
        return ConfigError(f"params{f' ({given})' if given else ''}: {text}")
    return ConfigError(f"params: {cls.__name__} refused its parameters: {text[:120]}")


@dataclass(frozen=True, kw_only=True)
class WindSpec:
    """A constant acceleration on one agent's velocity over ``[start, stop)``, m/s^2."""

    agent: int
    start: float
    stop: float
    acceleration: tuple[float, float, float]


@dataclass(frozen=True, kw_only=True)
class GustSpec:
    """Seeded random gusts on one agent (see :class:`sim.disturbances.Gust`)."""

    agent: int
    start: float
    stop: float
    std: tuple[float, float, float]
    tau: float = 1.0
    seed: int = 0


@dataclass(frozen=True, kw_only=True)
class PadSpec:
    """A static landing pad, ``[[pad]]``: a deck that does not move (a solo lander's target).

    Parameters
    ----------
    position
        Centre of the deck, m; its height is the deck plane of the landers that land on it.
    name
        Unique name (among agents and pads); ``None`` for ``pad0``, ``pad1``, ...
    size
        Deck ``(lx, ly)`` along world x and y, m; ``None`` for the scenario's
        ``platform_size``.
    """

    position: tuple[float, float, float]
    name: str | None = None
    size: float | tuple[float, float] | None = None


@dataclass(frozen=True, kw_only=True)
class Group:
    """One platform (an agent or a static pad) and the landers assigned to it.

    Each group negotiates its own theta by Algorithm 1 among its :attr:`members`; groups are
    independent. Derived from the scenario (:attr:`Scenario.groups`), never written.

    Attributes
    ----------
    name
        The platform's or the pad's name.
    platform
        Index of the platform agent, or ``None`` for a static pad.
    pad
        Index into :attr:`Scenario.pads` of the static pad, or ``None``.
    landers
        Indices of the landers, ascending.
    deck_size
        Deck ``(lx, ly)``, m, in the platform's body frame.
    deck_height
        Height of the deck plane, m (the scenario's ``platform_height`` on a platform agent,
        the pad's z on a static pad).
    centre
        A static pad's deck centre ``(x, y, z)``, m; ``None`` on a platform agent.
    """

    name: str
    platform: int | None
    pad: int | None
    landers: tuple[int, ...]
    deck_size: tuple[float, float]
    deck_height: float
    centre: tuple[float, float, float] | None = None

    @property
    def members(self) -> tuple[int, ...]:
        """The agents that negotiate theta: the platform agent (if any) and the landers,
        ascending (``M`` of Algorithm 1 is their number)."""
        return tuple(sorted(((self.platform,) if self.platform is not None else ())
                            + self.landers))


def deck_size(key: str, value: Any) -> tuple[float, float]:
    """A deck size given as one number (a square) or ``[lx, ly]``, each in (0, 20] m."""
    if real(value) is not None:
        side = number(key, value, 0.0, MAX_PLATFORM_SIZE, " m", open_low=True)
        return (side, side)
    try:
        items = list(value) if not isinstance(value, str | bytes) else None
    except TypeError:
        items = None
    vals = None if items is None else [real(v) for v in items]
    if (vals is None or len(vals) != 2
            or any(v is None or not 0.0 < v <= MAX_PLATFORM_SIZE for v in vals)):
        raise fail(key, value, f"[lx, ly] (or one number), each in (0, {MAX_PLATFORM_SIZE:g}] m")
    return (float(vals[0]), float(vals[1]))  # type: ignore[arg-type]


@dataclass(frozen=True, kw_only=True)
class Scenario:
    """Everything a closed-loop run needs. See :mod:`sim.scenario` for the fields."""

    name: str
    agents: tuple[AgentSpec, ...]
    description: str = ""
    duration: float = 30.0
    dt: float = 0.1
    horizon: float = 3.0
    eta: float = 0.1
    epsilon: float = 0.1
    terminal: str = "ellipsoid"
    solver: str = DEFAULT_SOLVER
    mode: str = "sequential"
    alpha_policy: str = "lemma2"
    platform_height: float = 0.0
    theta_box: tuple[float, float, float, float] | None = None
    platform_size: float | tuple[float, float] = 1.0
    landing_tolerance: float = 0.05
    integrator: str = "rk4"
    substeps: int = 10
    time_budget_ms: float | None = None
    winds: tuple[WindSpec, ...] = ()
    gusts: tuple[GustSpec, ...] = ()
    network: NetworkConfig = field(default_factory=NetworkConfig)
    faults: FaultConfig | None = None
    landing: LandingConfig = field(default_factory=LandingConfig)
    pads: tuple[PadSpec, ...] = ()

    def __post_init__(self) -> None:
        validate(self)

    @cached_property
    def names(self) -> tuple[str, ...]:
        """Each agent's name: its ``name``, or its kind and its index among that kind."""
        return agent_names(self.agents)

    @cached_property
    def pad_names(self) -> tuple[str, ...]:
        """Each static pad's name: its ``name``, or ``pad<j>``."""
        return tuple(p.name if p.name is not None else f"pad{j}"
                     for j, p in enumerate(self.pads))

    @cached_property
    def groups(self) -> tuple[Group, ...]:
        """The groups: one per platform agent (in agent order), then one per static pad."""
        return resolve_groups(self)

    def group_of(self, index: int) -> Group:
        """The group agent ``index`` belongs to."""
        for g in self.groups:
            if index in g.members:
                return g
        raise KeyError(index)

    @property
    def steps(self) -> int:
        """Sampling steps of the run, ``duration / dt``."""
        return round(self.duration / self.dt)

    @property
    def horizon_steps(self) -> int:
        """Prediction steps ``N = horizon / dt``."""
        return round(self.horizon / self.dt)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


# -- validation -----------------------------------------------------------------------------------

_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")


def validate(s: Scenario) -> None:
    """Check every field of a scenario; raise the first problem as a one-line ConfigError."""
    _validate_texts(s)
    _validate_timing(s)
    _validate_world(s)
    _validate_agents(s)
    _validate_disturbances(s)
    _validate_network_and_faults(s)


def _validate_texts(s: Scenario) -> None:
    if not isinstance(s.name, str) or not _NAME.fullmatch(s.name) or len(s.name) > MAX_NAME:
        raise fail("name", s.name, f"a plain file name: letters, digits and ._- (at most "
                   f"{MAX_NAME})")
    if (not isinstance(s.description, str) or len(s.description) > MAX_DESCRIPTION
            or not s.description.isprintable()):
        raise fail("description", s.description,
                   f"one line of at most {MAX_DESCRIPTION} printable characters")
    for key, allowed in (("terminal", TERMINALS), ("mode", MODES),
                         ("alpha_policy", ALPHA_POLICIES), ("integrator", INTEGRATORS)):
        if getattr(s, key) not in allowed:
            raise fail(key, getattr(s, key), f"one of {', '.join(allowed)}")
    if not isinstance(s.solver, str) or s.solver not in known_backends():
        raise fail("solver", s.solver, f"one of {', '.join(known_backends())}")


def _validate_timing(s: Scenario) -> None:
    dt = number("dt", s.dt, MIN_DT, MAX_DT, " s")
    horizon = real(s.horizon)
    if horizon is None or horizon <= 0:
        raise fail("horizon", s.horizon, "a positive number of seconds")
    n = steps_of("horizon", horizon, dt, "the prediction horizon T")
    if not MIN_HORIZON_STEPS <= n <= MAX_HORIZON_STEPS:
        raise fail("horizon", s.horizon, f"{MIN_HORIZON_STEPS} to {MAX_HORIZON_STEPS} "
                   f"sampling periods of dt = {dt:g} s (got {n})")
    duration = real(s.duration)
    if duration is None or duration <= 0:
        raise fail("duration", s.duration, "a positive number of seconds")
    if duration < dt * (1 - 1e-9):
        raise fail("duration", s.duration, f"at least one sampling period dt = {dt:g} s")
    if duration / dt > MAX_STEPS + 0.5:
        raise fail("duration", s.duration, f"at most {MAX_STEPS:,} sampling periods of "
                   f"dt = {dt:g} s ({MAX_STEPS * dt:g} s)")
    steps_of("duration", duration, dt, "a whole number of steps")
    integer("substeps", s.substeps, 1, MAX_SUBSTEPS)
    if s.time_budget_ms is not None:
        number("time_budget_ms", s.time_budget_ms, 0.0, 1e3 * dt,
               " ms (a controller step's budget, at most the sampling period dt)",
               open_low=True)


def _validate_world(s: Scenario) -> None:
    number("eta", s.eta, 0.0, MAX_ETA, " m", open_low=True)
    number("epsilon", s.epsilon, 0.0, MAX_EPSILON, open_low=True)
    number("platform_height", s.platform_height, MIN_PLATFORM_HEIGHT, MAX_PLATFORM_HEIGHT,
           " m (the deck plane above the platform vehicle's surface z = 0)")
    number("landing_tolerance", s.landing_tolerance, 0.0, MAX_LANDING_TOLERANCE, " m",
           open_low=True)
    if s.theta_box is not None:
        box = vector("theta_box", s.theta_box, 4, MAX_DISTANCE, " m")
        if box[0] > box[1] or box[2] > box[3]:
            raise fail("theta_box", s.theta_box, "[x_min, x_max, y_min, y_max], min <= max")


def _validate_agents(s: Scenario) -> None:
    agents = s.agents
    if not isinstance(agents, tuple | list) or not all(isinstance(a, AgentSpec) for a in agents):
        raise fail("agent", agents, "a tuple of AgentSpec")
    if len(agents) > MAX_AGENTS:
        raise fail("agent", f"{len(agents)} agents", f"at most {MAX_AGENTS}")
    if not agents:
        raise fail("agent", "no agents", "at least one [[agent]] table")
    if not isinstance(s.pads, tuple | list) or not all(isinstance(p, PadSpec) for p in s.pads):
        raise fail("pad", s.pads, "a tuple of PadSpec")
    if len(s.pads) > MAX_PADS:
        raise fail("pad", f"{len(s.pads)} pads", f"at most {MAX_PADS}")
    deck_size("platform_size", s.platform_size)
    for j, pad in enumerate(s.pads):
        _validate_pad(f"pad[{j}]", pad)
    _validate_names(s)
    for i, a in enumerate(agents):
        _validate_agent(i, a, s)
    for g in s.groups:
        weights = [agents[i].weight for i in g.members]
        if g.platform is None:
            continue  # a static pad: theta is the pad, the weights play no part
        if abs(sum(weights) / len(weights) - 1.0) > 1e-3:
            names = ", ".join(s.names[i] for i in g.members)
            raise fail("agent[].weight", weights,
                       f"weights with (1/M) sum c_i = 1 within group {g.name} ({names}: "
                       f"M = {len(weights)}, so they must sum to {len(weights)}, not "
                       f"{sum(weights):g})")


def agent_names(agents: Sequence[AgentSpec]) -> tuple[str, ...]:
    """Each agent's ``name``, or its vehicle kind and its index among the agents of that kind."""
    seen: dict[str, int] = {}
    names = []
    for a in agents:
        kind = a.vehicle.kind
        j = seen.get(kind, 0)
        seen[kind] = j + 1
        names.append(a.name if a.name is not None else f"{kind}{j}")
    return tuple(names)


def _validate_names(s: Scenario) -> None:
    for key, given in (*((f"agent[{i}].name", a.name) for i, a in enumerate(s.agents)),
                       *((f"pad[{j}].name", p.name) for j, p in enumerate(s.pads))):
        if given is not None and (not isinstance(given, str) or not _NAME.fullmatch(given)
                                  or len(given) > MAX_NAME):
            raise fail(key, given, f"a plain name: letters, digits and ._- (at most "
                       f"{MAX_NAME})")
    seen: dict[str, str] = {}
    keys = [*(f"agent[{i}]" for i in range(len(s.agents))),
            *(f"pad[{j}]" for j in range(len(s.pads)))]
    for key, name in zip(keys, (*s.names, *s.pad_names), strict=True):
        if name in seen:
            raise fail(f"{key}.name", name, f"a name no other agent or pad has ({seen[name]} "
                       "has it)")
        seen[name] = key


def _validate_pad(key: str, pad: PadSpec) -> None:
    vector(f"{key}.position", pad.position, 3, MAX_DISTANCE, " m")
    number(f"{key}.position[2]", pad.position[2], MIN_PLATFORM_HEIGHT, MAX_PLATFORM_HEIGHT,
           " m (the deck above the surface z = 0)")
    if pad.size is not None:
        deck_size(f"{key}.size", pad.size)


def resolve_groups(s: Scenario) -> tuple[Group, ...]:
    """The groups of a scenario: each lander joins the platform or pad it names in
    ``land_on`` (or the only one there is); each platform agent needs a lander.

    Raises
    ------
    ConfigError
        If a lander's ``land_on`` is missing where there is a choice, or names no platform or
        pad; if a platform agent has ``land_on``, or a lander ``platform_size``; if a platform
        has no lander.
    """
    names = s.names
    platforms = [i for i, a in enumerate(s.agents) if a.vehicle.role == "platform"]
    targets = [names[i] for i in platforms] + list(s.pad_names)
    landers: dict[str, list[int]] = {t: [] for t in targets}
    if not targets:
        raise fail("agent", ", ".join(f"{n} ({a.kind})" for n, a in zip(names, s.agents,
                                                                        strict=True)),
                   "a platform agent (e.g. boat) or a [[pad]] for the landers to land on")
    for i, a in enumerate(s.agents):
        key = f"agent[{i}]"
        if a.vehicle.role == "platform":
            if a.land_on is not None:
                raise fail(f"{key}.land_on", a.land_on, f"no land_on ({names[i]} is a platform)")
            if tuple(a.pad) != (0.0, 0.0):
                raise fail(f"{key}.pad", a.pad, f"no pad ({names[i]} is a platform: its "
                           "landers name their pads)")
            continue
        if a.platform_size is not None:
            raise fail(f"{key}.platform_size", a.platform_size,
                       f"no platform_size ({names[i]} is a lander: set it on its platform)")
        vector(f"{key}.pad", a.pad, 2, MAX_PLATFORM_SIZE, " m")
        if a.land_on is None:
            if len(targets) != 1:
                raise fail(f"{key}.land_on", None, "the name of its platform or pad, one of "
                           f"{', '.join(targets) or '(none: add a platform agent or a [[pad]])'}")
            target = targets[0]
        elif a.land_on not in landers:
            raise fail(f"{key}.land_on", a.land_on, "the name of a platform or pad, one of "
                       f"{', '.join(targets) or '(none: add a platform agent or a [[pad]])'}")
        else:
            target = a.land_on
        landers[target].append(i)
    if not any(s.agents[i].vehicle.role == "lander" for i in range(len(s.agents))):
        raise fail("agent", ", ".join(f"{n} ({a.kind}, platform)" for n, a in zip(names, s.agents,
                                                                   strict=True)),
                   "at least one agent whose vehicle is a lander (e.g. quadcopter)")
    groups = []
    default = deck_size("platform_size", s.platform_size)
    for p in platforms:
        spec = s.agents[p]
        size = (deck_size(f"agent[{p}].platform_size", spec.platform_size)
                if spec.platform_size is not None else default)
        if not landers[names[p]]:
            raise fail(f"agent[{p}]", names[p], "a platform with at least one lander (a "
                       f"lander's land_on = \"{names[p]}\")")
        groups.append(Group(name=names[p], platform=p, pad=None,
                            landers=tuple(landers[names[p]]), deck_size=size,
                            deck_height=float(s.platform_height)))
    for j, (pad, name) in enumerate(zip(s.pads, s.pad_names, strict=True)):
        if not landers[name]:
            raise fail(f"pad[{j}]", name, f"a pad with at least one lander (a lander's "
                       f"land_on = \"{name}\")")
        size = deck_size(f"pad[{j}].size", pad.size) if pad.size is not None else default
        groups.append(Group(name=name, platform=None, pad=j, landers=tuple(landers[name]),
                            deck_size=size, deck_height=float(pad.position[2]),
                            centre=tuple(float(v) for v in pad.position)))  # type: ignore[arg-type]
    for g in groups:
        half = (0.5 * g.deck_size[0], 0.5 * g.deck_size[1])
        for q in g.landers:
            x, y = s.agents[q].pad
            if abs(x) > half[0] or abs(y) > half[1]:
                raise fail(f"agent[{q}].pad", s.agents[q].pad, f"a point on {g.name}'s deck "
                           f"(|x| <= {half[0]:g}, |y| <= {half[1]:g} m)")
    return tuple(groups)


def _validate_agent(i: int, a: AgentSpec, s: Scenario) -> None:
    key = f"agent[{i}]"
    position = vector(f"{key}.position", a.position, 3, MAX_DISTANCE, " m")
    vector(f"{key}.velocity", a.velocity, 3, MAX_DISTANCE, " m/s")
    weight = real(a.weight)
    if weight is None or weight < 0:
        raise fail(f"{key}.weight", a.weight, "a non-negative number")
    number(f"{key}.yaw", a.yaw, -MAX_YAW, MAX_YAW, " rad")
    model = a.model()
    _validate_weights(key, a, model)
    x = initial_state(model, a)
    y = model.C @ x
    if not np.allclose(y, position, rtol=0.0, atol=1e-9):
        axes = ", ".join("xyz"[j] for j in range(3) if not np.any(model.C[j]))
        raise fail(f"{key}.position", a.position, f"{axes} = 0 ({a.kind} has no {axes} in its "
                   "output y = C x)")
    if model.role == "lander":
        deck = s.group_of(i).deck_height
        height = float(y[2]) - deck
        if height < 0:
            raise fail(f"{key}.position", a.position, f"a height at or above its deck plane "
                       f"z = {deck:g}")
        if s.landing_tolerance >= height:
            raise fail("landing_tolerance", s.landing_tolerance, f"less than the start height "
                       f"of {key} above the platform ({height:g} m): it would touch down at once")
    _validate_initial_state(key, a, model, x)


def _validate_weights(key: str, a: AgentSpec, model: Model) -> None:
    entries: list[float] = []
    for name, size in (("Q", model.nx), ("R", model.nu)):
        diag = getattr(a, f"{name}_diagonal")
        try:
            values = vector(f"{key}.{name}", diag, size, MAX_WEIGHT)
        except ConfigError:
            values = ()
        if len(values) != size or any(v < MIN_WEIGHT for v in values):
            raise fail(f"{key}.{name}", diag, f"{size} numbers in [{MIN_WEIGHT:g}, "
                       f"{MAX_WEIGHT:g}] (a positive-definite diagonal)")
        entries += values
    if max(entries) > MAX_WEIGHT_RATIO * min(entries):
        raise fail(f"{key}.Q", a.Q_diagonal, f"Q and R entries within a ratio of "
                   f"{MAX_WEIGHT_RATIO:g} of each other (got R = {shown(a.R_diagonal)}; the "
                   "Riccati equation of the terminal cost would be ill-conditioned)")


def _heading_index(model: Model) -> int | None:
    if model.heading_index is not None:
        return model.heading_index
    return model.state_names.index("psi") if "psi" in model.state_names else None


def initial_state(model: Model, spec: AgentSpec) -> FloatArray:
    """The agent's state at ``t0`` from its position, velocity and yaw.

    The position is mapped through the output matrix (``x = C^+ y``), the velocity onto the
    model's disturbance channels (its world-frame velocity states, in x, y, z order) and the
    yaw onto its heading state (``heading_index``, or the state named ``psi``).
    """
    x = np.linalg.pinv(model.C) @ np.asarray(spec.position, dtype=float)
    channels = list(model.disturbance_channels)
    x[channels] = np.asarray(spec.velocity, dtype=float)[:len(channels)]
    heading = _heading_index(model)
    if heading is not None:
        x[heading] = spec.yaw
    return x


def _validate_initial_state(key: str, a: AgentSpec, model: Model, x: FloatArray) -> None:
    """The initial state must be one the model can take and satisfy its constraints."""
    n_channels = len(model.disturbance_channels)
    if any(v != 0 for v in a.velocity[n_channels:]):
        axes = ", ".join(f"v{'xyz'[j]}" for j in range(n_channels, 3))
        raise fail(f"{key}.velocity", a.velocity, f"{axes} = 0 ({a.kind} has no such "
                   "velocity state)")
    if a.yaw != 0 and _heading_index(model) is None:
        raise fail(f"{key}.yaw", a.yaw, f"0 ({a.kind} has no heading state)")
    for j in np.flatnonzero((x > model.x_upper) | (x < model.x_lower)):
        raise fail(f"{key}.velocity", a.velocity, f"a state inside the constraints "
                   f"({model.x_lower[j]:g} <= {model.state_names[j]} <= "
                   f"{model.x_upper[j]:g})")
    for c in model.norm_constraints:
        if float(np.linalg.norm(x[list(c.indices)])) > c.bound:
            raise fail(f"{key}.velocity", a.velocity,
                       f"{c.name} <= {c.bound:g} (a state inside the constraints)")


def _validate_disturbances(s: Scenario) -> None:
    n = len(s.agents)
    if len(s.winds) + len(s.gusts) > MAX_WINDOWS:
        raise fail("wind", f"{len(s.winds)} winds and {len(s.gusts)} gusts",
                   f"at most {MAX_WINDOWS} in all")
    gust_time = 0.0
    items: list[tuple[str, WindSpec | GustSpec]] = [
        *((f"wind[{j}]", w) for j, w in enumerate(s.winds)),
        *((f"gust[{j}]", g) for j, g in enumerate(s.gusts))]
    for key, w in items:
        is_wind = isinstance(w, WindSpec)
        if not isinstance(w, WindSpec | GustSpec):
            raise fail(key, w, "a WindSpec" if key.startswith("wind") else "a GustSpec")
        agent = integer(f"{key}.agent", w.agent, 0, n - 1)
        start = number(f"{key}.start", w.start, 0.0, MAX_STEPS * MAX_DT, " s")
        stop = real(w.stop)
        if stop is None or stop <= start:
            raise fail(f"{key}.stop", w.stop, f"a finite time after start = {start:g} s")
        name = "acceleration" if is_wind else "std"
        vec = vector(f"{key}.{name}", w.acceleration if isinstance(w, WindSpec) else w.std, 3,
                     MAX_ACCELERATION, " m/s^2")
        if float(np.linalg.norm(vec)) > MAX_ACCELERATION:
            raise fail(f"{key}.{name}", vec, f"a norm of at most {MAX_ACCELERATION:g} m/s^2 "
                       "(about 2 g)")
        vehicle = s.agents[agent].vehicle
        channels = len(vehicle.disturbance_channels)
        if any(v != 0 for v in vec[channels:]):
            raise fail(f"{key}.{name}", vec, f"zero components beyond the {channels} "
                       f"velocity axes of agent {agent} ({s.agents[agent].kind})")
        if isinstance(w, GustSpec):
            if any(v < 0 for v in vec):
                raise fail(f"{key}.std", vec, "3 non-negative numbers")
            number(f"{key}.tau", w.tau, 0.0, MAX_TAU, " s", open_low=True)
            integer(f"{key}.seed", w.seed, 0, MAX_SEED)
            gust_time += stop - start
            if gust_time > MAX_GUST_TIME:
                raise fail(f"{key}.stop", w.stop, f"gust windows of at most {MAX_GUST_TIME:g} s "
                           "in all")


def _validate_network_and_faults(s: Scenario) -> None:
    if not isinstance(s.landing, LandingConfig):
        raise fail("landing", s.landing, "a LandingConfig")
    if not isinstance(s.network, NetworkConfig):
        raise fail("network", s.network, "a NetworkConfig")
    integer("network.delay_steps", s.network.delay_steps, 0, MAX_COUNT)
    integer("network.resend_after", s.network.resend_after, 1, MAX_COUNT)
    integer("network.seed", s.network.seed, 0, MAX_SEED)
    if s.faults is not None:
        if not isinstance(s.faults, FaultConfig):
            raise fail("faults", s.faults, "a FaultConfig or None")
        integer("faults.every", s.faults.every, 1, MAX_COUNT)
        integer("faults.seed", s.faults.seed, 0, MAX_SEED)
