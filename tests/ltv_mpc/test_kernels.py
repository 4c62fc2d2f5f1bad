"""A vehicle as a plug-in: the base class's checks, cached kernels, the one RK4, stabilizability.

The user vehicles below are written as a user would, outside the package: a planar double
integrator (a point mass pushed by two forces) and a unicycle (a rover that drives and turns).
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from ltv_mpc import Boat, ConfigError, DimensionError, Quadcopter
from ltv_mpc.discretize import (
    linearization_stabilizable,
    linearize,
    rk4_batch,
    rk4_step,
    rk4_substeps,
    rollout,
    unstabilizable_modes,
)
from ltv_mpc.models.base import Model, NormConstraint
from sim.plant import plant_step


def point_mass_rhs(x: Any, u: Any, p: Any, out: Any) -> None:
    out[0] = x[2]
    out[1] = x[3]
    out[2] = u[0] - p[0] * x[2]
    out[3] = u[1] - p[0] * x[3]


def point_mass_jac(x: Any, u: Any, p: Any, A: Any, B: Any) -> None:
    A[0, 2] = 1.0
    A[1, 3] = 1.0
    A[2, 2] = -p[0]
    A[3, 3] = -p[0]
    B[2, 0] = 1.0
    B[3, 1] = 1.0


@dataclass(frozen=True, kw_only=True)
class PointMass(Model):
    """Planar double integrator with linear drag ``d`` (1/s): ``p'' = u - d p'``."""

    kind: ClassVar[str] = "point_mass"
    role: ClassVar[str] = "platform"
    label: ClassVar[str] = "point mass"
    state_names: ClassVar[tuple[str, ...]] = ("px", "py", "vx", "vy")
    input_names: ClassVar[tuple[str, ...]] = ("ax", "ay")
    disturbance_channels: ClassVar[tuple[int, ...]] = (2, 3)
    rhs_kernel = staticmethod(point_mass_rhs)
    jac_kernel = staticmethod(point_mass_jac)

    d: float = 0.0

    def parameter_vector(self) -> np.ndarray:
        return np.array([self.d])

    C = property(lambda self: np.diag([1.0, 1.0, 0.0]) @ np.eye(3, 4))
    H_x = property(lambda self: np.eye(4, 3) * [1.0, 1.0, 0.0])
    H_u = property(lambda self: np.zeros((2, 3)))
    x_lower = property(lambda self: np.full(4, -np.inf))
    x_upper = property(lambda self: np.full(4, np.inf))
    u_lower = property(lambda self: np.full(2, -1.0))
    u_upper = property(lambda self: np.full(2, 1.0))
    norm_constraints = property(lambda self: (NormConstraint(indices=(2, 3), bound=5.0,
                                                             name="speed"),))


def unicycle_rhs(x: Any, u: Any, p: Any, out: Any) -> None:
    out[0] = u[0] * np.cos(x[2])
    out[1] = u[0] * np.sin(x[2])
    out[2] = u[1]


def unicycle_jac(x: Any, u: Any, p: Any, A: Any, B: Any) -> None:
    A[0, 2] = -u[0] * np.sin(x[2])
    A[1, 2] = u[0] * np.cos(x[2])
    B[0, 0] = np.cos(x[2])
    B[1, 0] = np.sin(x[2])
    B[2, 1] = 1.0


@dataclass(frozen=True, kw_only=True)
class Unicycle(PointMass):
    """A rover that drives (speed ``v``) and turns (rate ``omega``); no parameters."""

    kind: ClassVar[str] = "unicycle"
    state_names: ClassVar[tuple[str, ...]] = ("px", "py", "psi")
    input_names: ClassVar[tuple[str, ...]] = ("v", "omega")
    disturbance_channels: ClassVar[tuple[int, ...]] = ()
    heading_index: ClassVar[int | None] = 2
    rhs_kernel = staticmethod(unicycle_rhs)
    jac_kernel = staticmethod(unicycle_jac)

    C = property(lambda self: np.diag([1.0, 1.0, 0.0]))
    H_x = property(lambda self: np.diag([1.0, 1.0, 0.0]))
    x_lower = property(lambda self: np.full(3, -np.inf))
    x_upper = property(lambda self: np.full(3, np.inf))
    norm_constraints = property(lambda self: ())


# -- the base class ---------------------------------------------------------------------------

MEMBERS = {
    "kind": "'x'", "role": "'lander'", "label": "'x'", "state_names": "('p', 'v')",
    "input_names": "('a',)", "disturbance_channels": "(1,)",
    "rhs_kernel": "staticmethod(lambda x, u, p, out: None)",
    "jac_kernel": "staticmethod(lambda x, u, p, A, B: None)",
    "parameter_vector": "lambda self: np.zeros(0)",
    **{name: "property(lambda self: np.zeros(1))"
       for name in ("C", "H_x", "H_u", "x_lower", "x_upper", "u_lower", "u_upper")},
}


def define(members: dict[str, str], keywords: str = "") -> type:
    body = "\n".join(f"    {name} = {value}" for name, value in members.items())
    namespace = {"Model": Model, "np": np}
    exec(f"class Vehicle(Model{keywords}):\n{body}\n", namespace)
    return namespace["Vehicle"]  # type: ignore[no-any-return]


def test_a_complete_vehicle_is_accepted_and_gets_dispatchers():
    cls = define(MEMBERS)
    assert cls.rhs_compiled.py_func is cls.rhs_kernel


@pytest.mark.parametrize("member", sorted(MEMBERS))
def test_a_missing_member_fails_at_class_creation(member):
    members = {k: v for k, v in MEMBERS.items() if k != member}
    with pytest.raises(ConfigError, match=rf"^Vehicle: missing required member '{member}'") as e:
        define(members)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize(("member", "value"), [
    ("role", "'boat'"), ("state_names", "['p', 'v']"), ("state_names", "('p', 'p')"),
    ("disturbance_channels", "(2,)"), ("heading_index", "5"), ("kind", "''"),
])
def test_a_malformed_member_fails_at_class_creation(member, value):
    with pytest.raises(ConfigError, match=rf"^Vehicle\.{member}: got .*, expected"):
        define({**MEMBERS, member: value})


def test_an_abstract_intermediate_class_may_leave_members_to_its_subclasses():
    partial = {k: v for k, v in MEMBERS.items() if k not in ("H_u", "role")}
    base = define(partial, ", abstract=True")
    namespace = {"Base": base, "np": np}
    exec("class Concrete(Base):\n    role = 'platform'\n"
         "    H_u = property(lambda self: np.zeros(1))\n", namespace)
    assert namespace["Concrete"].role == "platform"
    with pytest.raises(ConfigError, match="missing required member 'H_u'"):
        exec("class Incomplete(Base):\n    role = 'platform'\n",
             {"Base": base})


# -- the one RK4 ------------------------------------------------------------------------------

@pytest.mark.parametrize("model", [Quadcopter(), Boat(), PointMass(d=0.3)], ids=lambda m: m.kind)
def test_plant_without_disturbance_equals_the_mpc_rollout_bit_for_bit(model):
    rng = np.random.default_rng(4)
    x = rng.uniform(-0.3, 0.3, model.nx)
    u = rng.uniform(0.5 * model.u_lower, 0.5 * model.u_upper)
    dt, substeps = 0.1, 10
    plant = plant_step(model, x, u, 0.0, dt, substeps=substeps)
    predicted = rollout(model, x, np.tile(u, (substeps, 1)), dt / substeps)[-1]
    assert np.array_equal(plant, predicted)
    assert np.array_equal(rk4_substeps(model, x, u, dt, 1), rk4_step(model, x, u, dt))


def test_plant_disturbance_is_an_acceleration_integrated_exactly():
    # p'' = u + w is a polynomial of degree 2 in t: RK4 integrates it exactly
    model = PointMass()
    x0 = np.array([1.0, -2.0, 0.5, 0.25])
    u = np.array([0.4, -0.2])
    w = np.array([0.3, 0.1])

    class ConstantPush:  # the plant reads a disturbance through these two members only
        active = True

        def __call__(self, times: np.ndarray) -> np.ndarray:
            return np.tile([0.0, 0.0, *w], (len(times), 1))

    x = plant_step(model, x0, u, 0.0, 0.5, ConstantPush(), substeps=3)  # type: ignore[arg-type]
    a = u + w
    np.testing.assert_allclose(x[:2], x0[:2] + 0.5 * x0[2:] + 0.125 * a, rtol=0, atol=1e-14)
    np.testing.assert_allclose(x[2:], x0[2:] + 0.5 * a, rtol=0, atol=1e-14)


@pytest.mark.parametrize("model", [Quadcopter(), Boat(), Unicycle()], ids=lambda m: m.kind)
def test_batch_rk4_of_the_verification_is_the_same_rk4(model):
    rng = np.random.default_rng(5)
    X = rng.uniform(-0.3, 0.3, (7, model.nx))
    U = rng.uniform(0.5 * model.u_lower, 0.5 * model.u_upper, (7, model.nu))
    batch = rk4_batch(lambda Z: model.f(Z, U), X, 0.05)
    for k in range(X.shape[0]):
        np.testing.assert_allclose(batch[k], rk4_step(model, X[k], U[k], 0.05), rtol=0,
                                   atol=1e-14)


@pytest.mark.parametrize("model", [PointMass(d=0.2), Unicycle()], ids=lambda m: m.kind)
def test_user_vehicle_rk4_sensitivities_match_central_differences(model):
    rng = np.random.default_rng(6)
    X = rng.uniform(-1.0, 1.0, (5, model.nx))
    U = rng.uniform(model.u_lower, model.u_upper, (5, model.nu))
    h, eps = 0.2, 1e-6
    A, B, F = linearize(model, X, U, h)
    for k in range(X.shape[0]):
        assert np.array_equal(F[k], rk4_step(model, X[k], U[k], h))
        for j, e in enumerate(np.eye(model.nx) * eps):
            fd = rk4_step(model, X[k] + e, U[k], h) - rk4_step(model, X[k] - e, U[k], h)
            np.testing.assert_allclose(A[k, :, j], fd / (2 * eps), atol=1e-8)
        for j, e in enumerate(np.eye(model.nu) * eps):
            fd = rk4_step(model, X[k], U[k] + e, h) - rk4_step(model, X[k], U[k] - e, h)
            np.testing.assert_allclose(B[k, :, j], fd / (2 * eps), atol=1e-8)


# -- stabilizability --------------------------------------------------------------------------

@pytest.mark.parametrize(("A", "B", "expected"), [
    ([[1.0, 1.0], [0.0, 1.0]], [[0.0], [1.0]], []),  # discrete double integrator
    ([[1.0, 1.0], [0.0, 1.0]], [[1.0], [0.0]], [1.0]),  # force on the position only
    ([[0.5, 0.0], [0.0, 2.0]], [[0.0], [1.0]], []),  # the unreachable mode decays
    ([[0.5, 0.0], [0.0, 2.0]], [[1.0], [0.0]], [2.0]),
    ([[1.0, 0.0], [0.0, -1.0]], [[1.0], [0.0]], [-1.0]),  # marginal counts
])
def test_unstabilizable_modes(A, B, expected):
    modes = unstabilizable_modes(np.array(A), np.array(B))
    np.testing.assert_allclose(np.sort(modes.real), expected, atol=1e-12)


def test_unicycle_at_rest_is_not_stabilizable_but_the_built_ins_are():
    # at rest the unicycle cannot move sideways: the lateral position is a mode at 1
    rover = Unicycle()
    x_bar, u_bar = rover.steady_state(np.zeros(3))
    assert not linearization_stabilizable(rover, x_bar, u_bar, 0.1)
    A, B, _ = linearize(rover, x_bar[None], u_bar[None], 0.1)
    np.testing.assert_allclose(unstabilizable_modes(A[0], B[0]), [1.0])
    # driving at speed 1 makes the lateral position reachable through the heading
    assert linearization_stabilizable(rover, x_bar, np.array([1.0, 0.0]), 0.1)
    for model in (Quadcopter(), Boat(), PointMass()):
        x_bar, u_bar = model.steady_state(np.zeros(3))
        assert linearization_stabilizable(model, x_bar, u_bar, 0.1)


# -- kernels cached on disk --------------------------------------------------------------------

PROBE = """
import importlib.util, json, sys
import numpy as np
spec = importlib.util.spec_from_file_location("user_vehicles", sys.argv[1])
vehicles = importlib.util.module_from_spec(spec)
sys.modules["user_vehicles"] = vehicles
spec.loader.exec_module(vehicles)
from ltv_mpc.discretize import kernels, rk4_substeps, rollout
model = vehicles.PointMass(d=0.1)
X = rollout(model, np.zeros(4), np.ones((3, 2)), 0.1)
rk4_substeps(model, np.zeros(4), np.ones(2), 0.1, 2, np.zeros((2, 4)))
module = kernels(vehicles.PointMass)
stats = [getattr(module, name).stats for name in ("rollout", "rk4_substeps")]
print(json.dumps({"hits": sum(sum(s.cache_hits.values()) for s in stats),
                  "misses": sum(sum(s.cache_misses.values()) for s in stats),
                  "x": X[-1].tolist()}))
"""


def test_a_user_vehicle_compiles_once_and_the_next_process_loads_it(tmp_path):
    env = {**os.environ, "LTV_MPC_CACHE": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop("NUMBA_DISABLE_JIT", None)
    runs = [subprocess.run([sys.executable, "-c", PROBE, __file__], env=env, cwd=tmp_path,
                           capture_output=True, text=True, check=True) for _ in range(2)]
    first, second = (json.loads(run.stdout) for run in runs)
    assert first["misses"] == 2 and first["hits"] == 0
    assert "compiling kernels for point mass, once" in runs[0].stderr
    assert second["misses"] == 0 and second["hits"] == 2
    assert "compiling" not in runs[1].stderr
    assert first["x"] == second["x"]
    generated = sorted(p.name for p in (tmp_path / "cache" / "kernels").glob("*.py"))
    assert len(generated) == 1 and generated[0].startswith("discretize_PointMass_")


def test_the_cache_key_follows_the_equations(tmp_path, monkeypatch):
    from ltv_mpc.models import kernels as kernel_cache

    monkeypatch.setenv("LTV_MPC_CACHE", str(tmp_path))
    assert kernel_cache.cache_dir() == Path(tmp_path) / "kernels"
    source = "x = 1\n"
    keys = {cls: kernel_cache._key(cls, source, ()) for cls in (PointMass, Unicycle, Boat)}
    assert len(set(keys.values())) == 3  # different equations, different files
    assert kernel_cache._key(PointMass, source, ()) == keys[PointMass]  # deterministic
    assert kernel_cache._key(PointMass, "x = 2\n", ()) != keys[PointMass]
    text = textwrap.dedent(source)
    path, written = kernel_cache._publish(tmp_path / "k.py", text)
    assert written and path.read_text() == text
    assert kernel_cache._publish(tmp_path / "k.py", "other\n") == (path, False)
    assert path.read_text() == text


def test_the_documented_example_is_a_complete_vehicle():
    import textwrap
    from dataclasses import dataclass as dataclass_

    from ltv_mpc.models import base

    namespace = {"np": np, "dataclass": dataclass_, "Model": Model}
    exec(textwrap.dedent(base.__doc__.split("complete::\n")[1]), namespace)
    model = namespace["PointMass"](a_max=2.0)
    np.testing.assert_array_equal(model.f([0, 0, 1, -1], [0.5, 2]), [1, -1, 0.5, 2])
    x_bar, u_bar = model.steady_state(np.array([3.0, 4.0, 5.0]))
    np.testing.assert_array_equal(model.output(x_bar), [3, 4, 0])  # on the ground
    np.testing.assert_array_equal(model.f(x_bar, u_bar), 0)  # at rest


# -- the boxes of an instance (check_bounds) ---------------------------------------------------


@dataclass(frozen=True, kw_only=True)
class Rover(PointMass):
    """docs/extending.md's rover: ``|u_j| <= a_max``, speed unbounded by the box."""

    kind: ClassVar[str] = "bounded_rover"
    a_max: float = 1.0
    u_lower = property(lambda self: np.full(2, -self.a_max))
    u_upper = property(lambda self: np.full(2, self.a_max))


@dataclass(frozen=True, kw_only=True)
class CheckedRover(Rover):
    """A vehicle with its own ``__post_init__`` (not calling the base's): still checked."""

    kind: ClassVar[str] = "checked_rover"
    d_max: float = 10.0

    def __post_init__(self) -> None:
        if self.d > self.d_max:
            raise ConfigError(f"CheckedRover.d: got {self.d}, expected at most {self.d_max}")


@pytest.mark.parametrize("cls", [Rover, CheckedRover])
@pytest.mark.parametrize(("a_max", "message"), [
    (-1.5, "u_upper[0] (ax): got -1.5, expected > u_lower[0] = 1.5"),
    (0.0, "u_upper[0] (ax): got 0.0, expected > u_lower[0] = 0.0"),
    (np.inf, "u_lower[0] (ax): got -inf, expected a finite number"),
    (np.nan, "u_lower[0] (ax): got nan, expected a finite number"),
])
def test_an_empty_or_unbounded_input_box_is_refused_naming_the_bound(cls, a_max, message):
    """An input interval must have an interior (the controller divides by and samples within
    ``u_upper - u_lower``): ``a_max <= 0`` makes it empty or a point, ``inf`` unbounded."""
    with pytest.raises(ConfigError) as info:
        cls(a_max=a_max)
    text = str(info.value)
    assert text.startswith(f"{cls.__qualname__}.{message}"), text
    assert "\n" not in text
    cls(a_max=1e-3)  # any positive bound leaves an interval


def test_state_boxes_may_be_unbounded_but_not_empty_or_nan():
    def with_box(lower, upper):
        @dataclass(frozen=True, kw_only=True)
        class Boxed(PointMass):
            kind: ClassVar[str] = "boxed"
            x_lower = property(lambda self: np.array(lower, dtype=float))
            x_upper = property(lambda self: np.array(upper, dtype=float))
        return Boxed

    inf = np.inf
    with_box([-inf, -inf, 0.0, -1.0], [inf, inf, 0.0, 1.0])()  # equal bounds hold a state
    cases = [
        ([-inf, -inf, -1.0, 2.0], [inf, inf, 1.0, 1.0],
         "Boxed.x_upper[3] (vy): got 1.0, expected >= x_lower[3] = 2.0"),
        ([-inf, np.nan, -1.0, -1.0], [inf, inf, 1.0, 1.0],
         "Boxed.x_lower[1] (py): got nan, expected a number or -inf (unbounded)"),
        ([inf, -inf, -1.0, -1.0], [inf, inf, 1.0, 1.0],
         "Boxed.x_lower[0] (px): got inf, expected a number or -inf (unbounded)"),
        ([-inf, -inf, -1.0, -1.0], [inf, -inf, 1.0, 1.0],
         "Boxed.x_upper[1] (py): got -inf, expected a number or inf (unbounded)"),
    ]
    for lower, upper, message in cases:
        with pytest.raises(ConfigError, match=re.escape(message)):
            with_box(lower, upper)()
    with pytest.raises(DimensionError, match=re.escape("Boxed.x_upper: got shape (3,)")):
        with_box([-1.0] * 4, [1.0] * 3)()
