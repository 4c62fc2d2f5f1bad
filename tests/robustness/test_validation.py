"""Bad input at every entry point: Python API, TOML scenarios (incl. property-based), CLI."""

import contextlib
import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ltv_mpc import MPC, ConfigError, DimensionError, LtvMpcError, SolverNotFound
from sim.cli import main
from sim.scenario import builtin, dumps, loads, scenario_from_dict

BASE = dumps(builtin("wind"))


def _with(text, old, new):
    assert old in text, old
    return text.replace(old, new, 1)


CASES = [
    ("dt = 0.1", "dt = 0.0", "dt"),
    ("dt = 0.1", "dt = -0.1", "dt"),
    ("horizon = 3.0", "horizon = 3.05", "horizon"),
    ("weight = 0.6666666666666666", "weight = 0.9", "agent[].weight"),
    ("Q = [30.0, 30.0,", "Q = [0.0, 30.0,", "agent[0].Q"),
    ("R = [1.0, 1.0, 1.0, 1.0]", "R = [1.0, 1.0]", "agent[0].R"),
    ('solver = "osqp"', 'solver = "nosuch"', "solver"),
    ('terminal = "ellipsoid"', 'terminal = "box"', "terminal"),
    ('name = "wind"', 'name = "../../etc/x"', "name"),
    ("velocity = [0.0, 0.0, 0.0]", "velocity = [20.0, 0.0, 0.0]", "agent[0].velocity"),
    ("velocity = [0.0, 0.0, 0.0]", "velocity = [0.0, 0.0, -5.0]", "agent[0].velocity"),
    ("position = [4.0, 2.0, 5.0]", "position = [4.0, 2.0, -1.0]", "agent[0].position"),
    ("position = [4.0, 2.0, 5.0]", "position = [nan, 2.0, 5.0]", "agent[0].position"),
    ("position = [4.0, 2.0, 5.0]", 'position = "up"', "agent[0].position"),
    ("position = [-3.0, -1.5, 0.0]", "position = [-3.0, -1.5, 1.0]", "agent[1].position"),
    ("agent = 0", "agent = 5", "wind[0].agent"),
    ("start = 0.5", "start = -1.0", "wind[0].start"),
    ("stop = 2.0", "stop = 0.1", "wind[0].stop"),
    ('mode = "sequential"', 'mode = "sequential"\ncolour = "red"', "colour"),
    ('mode = "sequential"', 'mode = "sequential"\n[network]\nloss = 1.0', "network.loss"),
    ('mode = "sequential"', 'mode = "sequential"\n[network]\ndelay_steps = 1.5',
     "network.delay_steps"),
    ('mode = "sequential"', 'mode = "sequential"\n[network]\njitter = 1', "network.jitter"),
    ('mode = "sequential"', 'mode = "sequential"\n[faults]\nevery = 0', "faults.every"),
]


@pytest.mark.parametrize(("old", "new", "field"), CASES)
def test_bad_scenario_entries_are_one_line_errors_naming_the_field(old, new, field):
    text = _with(BASE, old, new)
    if "[network]" in new or "[faults]" in new:  # tables go after the top-level keys
        head, table = new.split("\n", 1)
        text = _with(BASE, old, head) + "\n" + table + "\n"
    with pytest.raises(ConfigError) as info:
        loads(text, source="bad.toml")
    message = str(info.value)
    assert isinstance(info.value, ValueError) and isinstance(info.value, LtvMpcError)
    assert message.startswith("bad.toml: ") and field in message and "\n" not in message


def test_python_api_errors_are_ltv_mpc_value_errors(quad_setup):
    model, Q, R, ingredients = quad_setup
    kw = dict(horizon=3.0, dt=0.1, Q=Q, R=R, terminal="none", **ingredients)
    for bad in ({"dt": 0.0}, {"horizon": 3.05}, {"Q": -Q}, {"terminal": "box"}):
        with pytest.raises(ConfigError):
            MPC(model, **{**kw, **bad})
    with pytest.raises(SolverNotFound):
        MPC(model, **{**kw, "solver": "nosuch"})
    mpc = MPC(model, **kw)
    with pytest.raises(DimensionError, match="x0"):
        mpc.solve(np.zeros(8), np.zeros(3))
    with pytest.raises(ConfigError, match="theta"):
        mpc.solve(np.zeros(9), [np.nan, 0, 0])
    with pytest.raises(ConfigError, match="solver"):
        builtin("wind").replace(solver="nosuch")


@pytest.mark.parametrize(("argv", "needle"), [
    (["campaign", "--runs", "0"], "--runs: got '0', expected an integer >= 1"),
    (["campaign"], "--runs"),
    (["campaign", "--runs", "2", "--max-loss", "1.5"], "--max-loss"),
    (["loss-sweep", "--losses", "0,2"], "--losses"),
    (["simulate", "nominal", "--terminal", "box"], "--terminal"),
    (["simulate", "nominal", "--solver", "nosuch", "--no-plots"], "solver: got 'nosuch'"),
    (["frobnicate"], "frobnicate"),
])
def test_command_line_user_errors_are_one_line_exit_2(argv, needle, capsys, tmp_path):
    if argv[0] == "simulate":
        argv = [*argv, "--out", str(tmp_path / "o")]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ltv-mpc: error: ") and needle in err
    assert err.count("\n") == 1 and "Traceback" not in err


# -- property-based: the loader only ever returns a Scenario or raises ConfigError ----------

KEYS = ["name", "duration", "dt", "horizon", "eta", "epsilon", "terminal", "solver", "mode",
        "alpha_policy", "platform_height", "theta_box", "agent", "wind", "gust", "network",
        "faults", "kind", "position", "velocity", "weight", "Q", "R", "yaw", "start", "stop",
        "acceleration", "std", "tau", "seed", "loss", "delay_steps", "duplicate", "resend",
        "resend_after", "every", "substeps", "integrator"]
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                    st.sampled_from(["quadcopter", "boat", "osqp", "ack", "ellipsoid"]))
keys = st.sampled_from(KEYS) | st.text(max_size=6)
flat = scalars | st.lists(scalars, max_size=5)
tables = st.dictionaries(keys, flat, max_size=5)
values = flat | tables | st.lists(tables, max_size=3)  # two levels of nesting, as TOML tables


def _loads_or_config_error(data):
    try:
        scenario_from_dict(data)
    except ConfigError as exc:
        assert "\n" not in str(exc)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(keys, values, max_size=8))
def test_random_tables_never_raise_anything_but_config_error(data):
    _loads_or_config_error(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_one_mutated_entry_of_a_valid_scenario_never_breaks_the_loader(data):
    doc = tomllib.loads(BASE)
    table = data.draw(st.sampled_from(["top", "agent0", "agent1", "wind0", "network"]))
    target = {"top": doc, "agent0": doc["agent"][0], "agent1": doc["agent"][1],
              "wind0": doc["wind"][0], "network": doc.setdefault("network", {})}[table]
    key = data.draw(st.sampled_from(sorted(target) + KEYS[:12]))
    if data.draw(st.booleans()):
        target[key] = data.draw(values)
    else:
        target.pop(key, None)
    _loads_or_config_error(doc)


@settings(max_examples=50, deadline=None)
@given(st.text(max_size=200))
def test_random_text_is_a_config_error_or_a_scenario(text):
    with contextlib.suppress(ConfigError):
        loads(text)


@settings(max_examples=60, deadline=None)
@given(quad=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.06, 50)),
       boat=st.tuples(st.floats(-50, 50), st.floats(-50, 50)),
       loss=st.floats(0, 0.99), delay=st.integers(0, 5), resend=st.sampled_from(["none", "ack"]))
def test_valid_scenarios_round_trip_through_toml(quad, boat, loss, delay, resend):
    from sim.channel import NetworkConfig
    from sim.scenario import AgentSpec, Scenario

    s = Scenario(name="prop", agents=(
        AgentSpec(kind="quadcopter", position=quad, weight=1.0),
        AgentSpec(kind="boat", position=(*boat, 0.0), weight=1.0)),
        network=NetworkConfig(loss=loss, delay_steps=delay, resend=resend))
    back = loads(dumps(s))
    assert back == s and all(math.isfinite(v) for v in back.agents[0].position)
