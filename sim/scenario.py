"""Scenarios: frozen dataclasses, built-ins, and a strict TOML format (read with tomllib).

A scenario file::

    name = "my-case"            # optional, default the file stem
    duration = 30.0             # simulated time limit, s
    dt = 0.1                    # sampling period, s
    horizon = 3.0               # prediction horizon T, s (a multiple of dt)
    eta = 0.1                   # theta step, m
    epsilon = 0.1               # rendezvous (m^2) and stopping (m) tolerance
    terminal = "ellipsoid"      # "ellipsoid" | "polytope" | "none"
    solver = "osqp"             # "osqp", "clarabel", or any qpsolvers name
    mode = "sequential"         # or "parallel"
    alpha_policy = "lemma2"     # "lemma2" | "capped" | "fixed"
    platform_height = 0.0       # optional: Theta's plane, m
    theta_box = [-50, 50, -50, 50]   # optional: Theta's xy box, m
    platform_size = 1.0         # optional: side of the square platform, m
    landing_tolerance = 0.05    # optional: touchdown height above the platform, m
    integrator = "rk4"          # optional: "rk4" | "solve_ivp"
    substeps = 10               # optional: RK4 substeps per period
    [[agent]]                   # one table per agent
    kind = "quadcopter"         # or "boat"
    position = [4.0, 2.0, 5.0]  # y_i(t0), m (a boat's z must be 0)
    velocity = [0.0, 0.0, 0.0]  # optional, m/s
    yaw = 0.0                   # optional, rad
    weight = 0.6667             # c_i of eq. 11
    Q = [30, 30, 6, 1, 1, 1, 1, 1, 1]   # optional diagonal, default the paper's
    R = [1, 1, 1, 1]                     # optional diagonal, default identity
    [[wind]]                    # optional, any number: constant acceleration over a window
    agent = 0
    start = 0.5
    stop = 2.0
    acceleration = [0.0, 8.0, 0.0]   # m/s^2
    [[gust]]                    # optional, any number: seeded Gauss-Markov acceleration
    agent = 0
    start = 0.0
    stop = 5.0
    std = [1.0, 1.0, 0.0]       # m/s^2
    tau = 1.0                   # s
    seed = 0
    [network]                   # optional: channel imperfections (default perfect)
    delay_steps = 0
    loss = 0.0
    duplicate = 0.0
    seed = 0
    resend = "none"             # or "ack": versions, acknowledgements, resends (sim.channel)
    resend_after = 3            # steps without every ack before a resend
    [faults]                    # optional: injected QP failures (sim.faults), per agent
    every = 5                   # one solve in 5 fails
    seed = 0                    # agent i uses seed + i
    mode = "failed"             # "failed" | "max_iterations" | "infeasible" | "non_finite"

Scenario files are data: they are parsed by :mod:`tomllib` and nothing in them is evaluated.
``name`` must be a plain file name (letters, digits, ``._-``), so that the default output
folder ``runs/<name>-<time>/`` stays under ``runs/``. Initial states must satisfy the state
constraints of the model (speed, vertical speed), a quadcopter must start at or above the
platform plane, and the solver must be a known backend name.

Unknown keys and wrong values raise :class:`ltv_mpc.ConfigError` with a one-line message that
names the key (``agent[1].kind: got 'car', expected one of boat, quadcopter``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.errors import ConfigError
from ltv_mpc.models.base import FloatArray, Model
from sim.agent import make_model
from sim.channel import NetworkConfig
from sim.faults import FaultConfig
from sim.rendezvous import ALPHA_POLICIES

KINDS = ("quadcopter", "boat")
MODES = ("sequential", "parallel")
TERMINALS = ("ellipsoid", "polytope", "none")
INTEGRATORS = ("rk4", "solve_ivp")

#: The paper's weights (section 5).
DEFAULT_Q: dict[str, tuple[float, ...]] = {"quadcopter": (30, 30, 6, 1, 1, 1, 1, 1, 1),
                                           "boat": (5, 5, 1, 1, 1, 1)}
DEFAULT_R: dict[str, tuple[float, ...]] = {"quadcopter": (1, 1, 1, 1), "boat": (1, 1, 1)}
SIZES: dict[str, tuple[int, int]] = {"quadcopter": (9, 4), "boat": (6, 3)}


@dataclass(frozen=True, kw_only=True)
class AgentSpec:
    """One agent of a scenario.

    Parameters
    ----------
    kind
        ``"quadcopter"`` or ``"boat"``.
    position
        Initial output ``y_i(t0)``, metres.
    weight
        ``c_i`` of eq. 11.
    velocity
        Initial velocity, m/s.
    yaw
        Initial heading, rad.
    Q, R
        Diagonal weights; ``None`` for the paper's.
    """

    kind: str
    position: tuple[float, float, float]
    weight: float
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    Q: tuple[float, ...] | None = None
    R: tuple[float, ...] | None = None

    @property
    def Q_diagonal(self) -> tuple[float, ...]:
        """The stage state weight's diagonal (the paper's by default)."""
        return self.Q if self.Q is not None else DEFAULT_Q[self.kind]

    @property
    def R_diagonal(self) -> tuple[float, ...]:
        """The stage input weight's diagonal (identity by default)."""
        return self.R if self.R is not None else DEFAULT_R[self.kind]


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
class Scenario:
    """Everything a closed-loop run needs. See the module docstring for the fields."""

    name: str
    agents: tuple[AgentSpec, ...]
    duration: float = 30.0
    dt: float = 0.1
    horizon: float = 3.0
    eta: float = 0.1
    epsilon: float = 0.1
    terminal: str = "ellipsoid"
    solver: str = "osqp"
    mode: str = "sequential"
    alpha_policy: str = "lemma2"
    platform_height: float = 0.0
    theta_box: tuple[float, float, float, float] | None = None
    platform_size: float = 1.0
    landing_tolerance: float = 0.05
    integrator: str = "rk4"
    substeps: int = 10
    winds: tuple[WindSpec, ...] = ()
    gusts: tuple[GustSpec, ...] = ()
    network: NetworkConfig = field(default_factory=NetworkConfig)
    faults: FaultConfig | None = None

    def __post_init__(self) -> None:
        _validate(self)

    def replace(self, **changes: Any) -> Scenario:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)


# -- validation ----------------------------------------------------------------------------------

def _fail(key: str, value: object, expected: str) -> ConfigError:
    return ConfigError(f"{key}: got {value!r}, expected {expected}")


def _shown(key: object) -> str:
    """A key as written, quoted when it is not a plain name (keeps messages on one line)."""
    text = str(key)
    return text if text.replace("-", "_").isidentifier() else repr(text)


_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]*")


def _numbers(value: Any) -> list[float] | None:
    """The entries of a vector as floats, or ``None`` if they are not all real numbers."""
    try:
        items = list(value)
    except TypeError:
        return None
    if not all(isinstance(v, int | float | np.integer | np.floating) and not isinstance(v, bool)
               for v in items):
        return None
    return [float(v) for v in items]


def _finite_vector(key: str, value: Any, size: int) -> None:
    vec = _numbers(value)
    if vec is None or len(vec) != size or not all(math.isfinite(v) for v in vec):
        shown = list(value) if isinstance(value, tuple) else value
        raise _fail(key, shown, f"{size} finite numbers")


def _validate(s: Scenario) -> None:
    if not isinstance(s.name, str) or not _NAME.fullmatch(s.name) or len(s.name) > 100:
        raise _fail("name", s.name, "a plain file name: letters, digits and ._- (at most 100)")
    for key in ("duration", "dt", "horizon", "eta", "epsilon", "platform_size",
                "landing_tolerance"):
        value = getattr(s, key)
        if not (isinstance(value, float | int) and math.isfinite(value) and value > 0):
            raise _fail(key, value, "a positive number")
    steps = s.horizon / s.dt
    if abs(steps - round(steps)) > 1e-9 * max(steps, 1.0):
        raise _fail("horizon", s.horizon, f"a multiple of dt = {s.dt}")
    for key, allowed in (("terminal", TERMINALS), ("mode", MODES),
                         ("alpha_policy", ALPHA_POLICIES), ("integrator", INTEGRATORS)):
        if getattr(s, key) not in allowed:
            raise _fail(key, getattr(s, key), f"one of {', '.join(allowed)}")
    from ltv_mpc.solvers import known_backends

    if s.solver not in known_backends():
        raise _fail("solver", s.solver, f"one of {', '.join(known_backends())}")
    if not (isinstance(s.platform_height, float | int) and math.isfinite(s.platform_height)):
        raise _fail("platform_height", s.platform_height, "a finite number")
    if s.theta_box is not None:
        _finite_vector("theta_box", s.theta_box, 4)
    if not isinstance(s.network, NetworkConfig):
        raise _fail("network", s.network, "a NetworkConfig")
    if s.faults is not None and not isinstance(s.faults, FaultConfig):
        raise _fail("faults", s.faults, "a FaultConfig or None")
    if not (isinstance(s.substeps, int) and s.substeps >= 1):
        raise _fail("substeps", s.substeps, "an integer >= 1")
    if s.theta_box is not None and (len(s.theta_box) != 4 or s.theta_box[0] > s.theta_box[1]
                                    or s.theta_box[2] > s.theta_box[3]):
        raise _fail("theta_box", list(s.theta_box), "[x_min, x_max, y_min, y_max], min <= max")
    if not s.agents:
        raise ConfigError("agent: got no agents, expected at least one [[agent]] table")
    for i, a in enumerate(s.agents):
        _validate_agent(f"agent[{i}]", a, s.platform_height)
    total = sum(a.weight for a in s.agents) / len(s.agents)
    if abs(total - 1.0) > 1e-3:
        raise _fail("agent[].weight", [a.weight for a in s.agents],
                    f"weights with (1/M) sum c_i = 1 (sum = {len(s.agents)})")
    specs: tuple[tuple[str, tuple[WindSpec | GustSpec, ...]], ...] = (
        ("wind", s.winds), ("gust", s.gusts))
    for kind, items in specs:
        for j, w in enumerate(items):
            key = f"{kind}[{j}]"
            _validate_window(key, w, len(s.agents))
            vec = w.acceleration if isinstance(w, WindSpec) else w.std
            name = "acceleration" if isinstance(w, WindSpec) else "std"
            _finite_vector(f"{key}.{name}", vec, 3)
            if s.agents[w.agent].kind == "boat" and vec[2] != 0:
                raise _fail(f"{key}.{name}", list(vec), "a zero z component on a boat")
            if isinstance(w, GustSpec):
                if not all(v >= 0 for v in vec):
                    raise _fail(f"{key}.std", list(vec), "3 non-negative numbers")
                if not (isinstance(w.tau, float | int) and math.isfinite(w.tau) and w.tau > 0):
                    raise _fail(f"{key}.tau", w.tau, "a positive number")
                if isinstance(w.seed, bool) or not isinstance(w.seed, int) or w.seed < 0:
                    raise _fail(f"{key}.seed", w.seed, "an integer >= 0")


def _validate_window(key: str, w: WindSpec | GustSpec, n_agents: int) -> None:
    if isinstance(w.agent, bool) or not (isinstance(w.agent, int) and 0 <= w.agent < n_agents):
        raise _fail(f"{key}.agent", w.agent, f"an agent index in 0..{n_agents - 1}")
    if not (isinstance(w.start, float | int) and math.isfinite(w.start) and w.start >= 0):
        raise _fail(f"{key}.start", w.start, "a finite time >= 0")
    if not (isinstance(w.stop, float | int) and w.stop > w.start):
        raise _fail(f"{key}.stop", w.stop, f"a time after start = {w.start}")


def _validate_agent(key: str, a: AgentSpec, platform_height: float) -> None:
    if a.kind not in KINDS:
        raise _fail(f"{key}.kind", a.kind, f"one of {', '.join(sorted(KINDS))}")
    for name in ("position", "velocity"):
        _finite_vector(f"{key}.{name}", getattr(a, name), 3)
    if a.kind == "boat" and (a.position[2] != 0 or a.velocity[2] != 0):
        raise _fail(f"{key}.position", list(a.position),
                    "z = 0 for a boat (its output is [px, py, 0]), and vz = 0")
    if not (isinstance(a.weight, float | int) and math.isfinite(a.weight) and a.weight >= 0):
        raise _fail(f"{key}.weight", a.weight, "a non-negative number")
    if not (isinstance(a.yaw, float | int) and math.isfinite(a.yaw)):
        raise _fail(f"{key}.yaw", a.yaw, "a finite number")
    nx, nu = SIZES[a.kind]
    for name, size in (("Q", nx), ("R", nu)):
        diag = getattr(a, name)
        if diag is None:
            continue
        values = _numbers(diag)
        if values is None or len(values) != size or not all(math.isfinite(v) and v > 0
                                                            for v in values):
            raise _fail(f"{key}.{name}", diag, f"{size} positive numbers (a positive-definite "
                        "diagonal)")
    if a.kind == "quadcopter" and a.position[2] < platform_height:
        raise _fail(f"{key}.position", list(a.position),
                    f"a height at or above the platform plane z = {platform_height}")
    _validate_initial_state(key, a)


def _validate_initial_state(key: str, a: AgentSpec) -> None:
    """The initial state must satisfy the model's state constraints."""
    model = make_model(a.kind)
    x = initial_state(model, a)
    for j in np.flatnonzero((x > model.x_upper) | (x < model.x_lower)):
        raise _fail(f"{key}.velocity", list(a.velocity), f"a state inside the constraints "
                    f"({j}: {model.x_lower[j]:g} <= x[{j}] <= {model.x_upper[j]:g})")
    for c in model.norm_constraints:
        if float(np.linalg.norm(x[list(c.indices)])) > c.bound:
            raise _fail(f"{key}.velocity", list(a.velocity),
                        f"{c.name} <= {c.bound:g} (a state inside the constraints)")


def initial_state(model: Model, spec: AgentSpec) -> FloatArray:
    """The agent's state at ``t0`` from its position, velocity and yaw."""
    x = np.zeros(model.nx)
    if model.kind == "quadcopter":
        x[0:3] = spec.position
        x[3:6] = spec.velocity
        x[8] = spec.yaw
    else:
        x[0:2] = spec.position[:2]
        x[2] = spec.yaw
        x[3:5] = spec.velocity[:2]
    return x


# -- TOML ------------------------------------------------------------------------------------------

_TOP_KEYS = {f.name for f in dataclasses.fields(Scenario)} - {"agents", "winds", "gusts",
                                                              "network", "faults"}
_TABLES = {"agent": (AgentSpec, "agents"), "wind": (WindSpec, "winds"),
           "gust": (GustSpec, "gusts")}
_VECTORS = {"position", "velocity", "acceleration", "std", "Q", "R", "theta_box"}
_INTS = {"agent", "seed", "substeps", "delay_steps", "resend_after", "every"}
_STRINGS = {"name", "kind", "terminal", "solver", "mode", "alpha_policy", "integrator",
            "resend"}


def _convert(key: str, name: str, value: Any) -> Any:
    """Check the TOML type of one value and convert it to the dataclass type."""
    if name in _STRINGS:
        if not isinstance(value, str):
            raise _fail(key, value, "a string")
        return value
    if name in _INTS:
        if isinstance(value, bool) or not isinstance(value, int):
            raise _fail(key, value, "an integer")
        return value
    if name in _VECTORS:
        if not isinstance(value, list) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in value):
            raise _fail(key, value, "an array of numbers")
        return tuple(float(v) for v in value)
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise _fail(key, value, "a number")
    return float(value)


def _build(cls: type, key: str, table: Any) -> Any:
    if not isinstance(table, Mapping):
        raise _fail(key, table, "a table")
    fields_ = {f.name: f for f in dataclasses.fields(cls)}
    required = {n for n, f in fields_.items()
                if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING}
    kwargs = {}
    for name, value in table.items():
        if name not in fields_:
            raise ConfigError(f"{key}.{_shown(name)}: unknown key, expected one of "
                              f"{', '.join(sorted(fields_))}")
        kwargs[name] = _convert(f"{key}.{name}", name, value)
    missing = sorted(required - set(kwargs))
    if missing:
        raise ConfigError(f"{key}.{missing[0]}: missing required key")
    return cls(**kwargs)


def scenario_from_dict(data: Mapping[str, Any], *, default_name: str = "scenario") -> Scenario:
    """Build and validate a :class:`Scenario` from the parsed TOML tables."""
    kwargs: dict[str, Any] = {"name": default_name}
    allowed = sorted(_TOP_KEYS | set(_TABLES) | {"network", "faults"})
    for key, value in data.items():
        if key in _TABLES:
            cls, target = _TABLES[key]
            if not isinstance(value, list):
                raise _fail(key, value, f"an array of tables [[{key}]]")
            kwargs[target] = tuple(_build(cls, f"{key}[{i}]", t) for i, t in enumerate(value))
        elif key == "network":
            kwargs["network"] = _build(NetworkConfig, "network", value)
        elif key == "faults":
            kwargs["faults"] = _build(FaultConfig, "faults", value)
        elif key in _TOP_KEYS:
            kwargs[key] = _convert(key, key, value)
        else:
            raise ConfigError(f"{_shown(key)}: unknown key, expected one of "
                              f"{', '.join(allowed)}")
    if "agents" not in kwargs:
        raise ConfigError("agent: missing, expected at least one [[agent]] table")
    return Scenario(**kwargs)


def loads(text: str, *, source: str = "<string>", default_name: str = "scenario") -> Scenario:
    """Parse a scenario from TOML text.

    Raises
    ------
    ConfigError
        On a TOML syntax error or an invalid entry, with ``source`` in the message.
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: invalid TOML: {exc}") from None
    try:
        return scenario_from_dict(data, default_name=default_name)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except ValueError as exc:  # a dataclass's own validation (e.g. NetworkConfig)
        raise ConfigError(f"{source}: {exc}") from None


def builtin_names() -> tuple[str, ...]:
    """Names of the built-in scenarios."""
    folder = resources.files("sim") / "scenarios"
    return tuple(sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml")))


def builtin(name: str) -> Scenario:
    """A built-in scenario by name.

    Raises
    ------
    ConfigError
        If there is no such built-in.
    """
    if name not in builtin_names():
        raise ConfigError(f"scenario: got {name!r}, expected a TOML file or one of "
                          f"{', '.join(builtin_names())}")
    text = (resources.files("sim") / "scenarios" / f"{name}.toml").read_text()
    return loads(text, source=f"built-in {name}", default_name=name)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in by name, or a TOML file by path.

    Raises
    ------
    FileNotFoundError
        If a path that looks like a file (``.toml`` suffix or a separator) does not exist.
    ConfigError
        On an unknown built-in name or an invalid file.
    """
    text = str(name_or_path)
    path = Path(text)
    if text in builtin_names():
        return builtin(text)
    if path.suffix == ".toml" or "/" in text or path.exists():
        if not path.is_file():
            raise FileNotFoundError(f"scenario file not found: {text}")
        return loads(path.read_text(), source=str(path), default_name=path.stem)
    return builtin(text)


def _fmt(value: Any) -> str:
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, tuple | list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} as TOML")


def _table_lines(obj: Any, skip_defaults: bool) -> list[str]:
    lines = []
    for f in dataclasses.fields(obj):
        if not f.init:
            continue
        value = getattr(obj, f.name)
        if value is None:
            continue
        if skip_defaults and f.default is not dataclasses.MISSING and value == f.default:
            continue
        lines.append(f"{f.name} = {_fmt(value)}")
    return lines


def dumps(scenario: Scenario) -> str:
    """The scenario as TOML text (loads back to an equal scenario)."""
    lines = [f"# ltv-mpc scenario {scenario.name!r}"]
    for f in dataclasses.fields(scenario):
        if f.name in ("agents", "winds", "gusts", "network", "faults"):
            continue
        value = getattr(scenario, f.name)
        if value is not None:
            lines.append(f"{f.name} = {_fmt(value)}")
    for table, attr in (("agent", "agents"), ("wind", "winds"), ("gust", "gusts")):
        for obj in getattr(scenario, attr):
            lines += ["", f"[[{table}]]", *_table_lines(obj, skip_defaults=False)]
    if scenario.network != NetworkConfig():
        lines += ["", "[network]", *_table_lines(scenario.network, skip_defaults=False)]
    if scenario.faults is not None:
        lines += ["", "[faults]", *_table_lines(scenario.faults, skip_defaults=False)]
    return "\n".join(lines) + "\n"
