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
    ('solver = "osqp_ipm"', 'solver = "nosuch"', "solver"),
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


# -- every class of bad input from the fuzzing report: a one-line error naming file and key --

def _set(key, value):
    """Replace the first line ``key = ...`` of the wind scenario."""
    def edit(text):
        lines = text.splitlines()
        i = next(i for i, line in enumerate(lines) if line.startswith(f"{key} = "))
        lines[i] = f"{key} = {value}"
        return "\n".join(lines) + "\n"
    return edit


def _append(extra):
    return lambda text: text + extra


ISSUE_CASES = [
    # tracebacks in the report
    ("Q = 1e300", lambda t: t.replace("Q = [30.0", "Q = [1e300", 1), "agent[0].Q", "[0.001, 1000]"),
    ("Q = 1e-300", lambda t: t.replace("Q = [30.0", "Q = [1e-300", 1), "agent[0].Q",
     "[0.001, 1000]"),
    ("R = 1e300", lambda t: t.replace("R = [1.0, 1.0, 1.0]", "R = [1e300, 1.0, 1.0]", 1),
     "agent[1].R", "[0.001, 1000]"),
    ("ill-conditioned", lambda t: t.replace("Q = [30.0", "Q = [900.0", 1).replace(
        "R = [1.0, 1.0, 1.0, 1.0]", "R = [0.01, 1.0, 1.0, 1.0]", 1), "agent[0].Q",
     "ratio of 10000"),
    ("horizon = 1e9", _set("horizon", "1e9"), "horizon", "3 to 200 sampling periods"),
    ("dt = 1e-300", _set("dt", "1e-300"), "dt", "[0.001, 1] s"),
    ("substeps = 10**30", _set("substeps", "1" + "0" * 30), "substeps", "64-bit integer"),
    ("substeps = 1e9", _set("substeps", "1000000000"), "substeps", "[1, 100]"),
    ("duration = 0.01", _set("duration", "0.01"), "duration", "at least one sampling period"),
    ("faults every = 10**30", _append("\n[faults]\nevery = 1" + "0" * 30 + "\n"), "faults.every",
     "64-bit integer"),
    ("faults every = 10**9", _append("\n[faults]\nevery = 1000000000\n"), "faults.every",
     "[1, 1,000,000]"),
    ("integer past the digit limit", _set("dt", "9" * 5000), "invalid TOML", "digits"),
    # resources bounded up front
    ("dt = 1e-9, horizon = 3e-8", lambda t: _set("horizon", "3e-8")(_set("dt", "1e-9")(t)), "dt",
     "[0.001, 1] s"),
    ("too many steps", _set("duration", "3000.0"), "duration", "at most 20,000 sampling periods"),
    ("two platforms, land_on missing", _append(
        '\n[[agent]]\nkind = "boat"\nposition = [0.0, 0.0, 0.0]\nweight = 1.0\n'),
     "agent[0].land_on", "the name of its platform or pad, one of boat0, boat1"),
    ("platform alone", lambda t: t.replace('kind = "quadcopter"', 'kind = "boat"').replace(
        "position = [4.0, 2.0, 5.0]", "position = [4.0, 2.0, 0.0]").replace(
        "Q = [30.0, 30.0, 6.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]", "Q = [5.0, 5.0, 1.0, 1.0, 1.0, 1.0]"
    ).replace("R = [1.0, 1.0, 1.0, 1.0]", "R = [1.0, 1.0, 1.0]").replace(
        "acceleration = [0.0, 8.0, 0.0]", "acceleration = [0.0, 1.0, 0.0]"), "agent",
     "at least one agent whose vehicle is a lander"),
    ("too many winds", _append("".join("\n[[wind]]\nagent = 0\nstart = 0.0\nstop = 1.0\n"
                                       "acceleration = [0.0, 1.0, 0.0]\n" for _ in range(101))),
     "wind", "at most 100"),
    ("gust window too long", _append("\n[[gust]]\nagent = 0\nstart = 0.0\nstop = 1e9\n"
                                     "std = [1.0, 1.0, 0.0]\n"), "gust[0].stop", "3600 s"),
    # physically meaningless values
    ("platform below the water", _set("platform_height", "-100.0"), "platform_height",
     "[0, 100] m"),
    ("landing tolerance above start", lambda t: _set("landing_tolerance", "0.8")(t).replace(
        "position = [4.0, 2.0, 5.0]", "position = [4.0, 2.0, 0.5]"), "landing_tolerance",
     "less than the start height of agent[0]"),
    ("landing tolerance of 5 m", _set("landing_tolerance", "5.0"), "landing_tolerance",
     "(0, 1] m"),
    ("1 km platform", _set("platform_size", "1000.0"), "platform_size", "(0, 20] m"),
    ("wind of 1e6", lambda t: t.replace("[0.0, 8.0, 0.0]", "[0.0, 1e6, 0.0]"),
     "wind[0].acceleration", "at most 20 m/s^2"),
    ("wind of 15 + 15", lambda t: t.replace("[0.0, 8.0, 0.0]", "[15.0, 15.0, 0.0]"),
     "wind[0].acceleration", "norm of at most 20 m/s^2"),
    ("yaw = 1e300", lambda t: t.replace("yaw = 0.0", "yaw = 1e300", 1), "agent[0].yaw",
     "rad"),
    ("dt = 3", _set("dt", "3.0"), "dt", "[0.001, 1] s"),
    ("horizon of 2 steps", _set("horizon", "0.2"), "horizon", "3 to 200 sampling periods"),
    ("eta = 1e300", _set("eta", "1e300"), "eta", "(0, 10] m"),
    ("duration not a multiple", _set("duration", "30.05"), "duration",
     "a positive multiple of dt = 0.1 s"),
    ("wind on a boat's z", lambda t: t.replace("agent = 0", "agent = 1").replace(
        "[0.0, 8.0, 0.0]", "[0.0, 1.0, 1.0]"), "wind[0].acceleration",
     "zero components beyond the 2 velocity axes"),
    ("wind stop = inf", _set("stop", "inf"), "wind[0].stop", "a finite time after start"),
    ("bool for a number", _set("dt", "true"), "dt", "a number"),
    ("10 MB of name", _set("name", '"' + "x" * 5000 + '"'), "name", "(5000 characters)"),
]


@pytest.mark.parametrize(("case", "edit", "key", "reason"), ISSUE_CASES,
                         ids=[c[0] for c in ISSUE_CASES])
def test_each_class_of_bad_input_is_refused_with_file_key_and_reason(case, edit, key, reason,
                                                                     tmp_path):
    from sim.scenario import load_scenario

    path = tmp_path / "case.toml"
    path.write_text(edit(BASE), encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}"), message
    assert reason in message and "\n" not in message and len(message) <= 300, message


def test_the_base_of_the_issue_cases_is_valid():
    assert loads(BASE).name == "wind"  # each case above fails for its own edit only


@pytest.mark.parametrize(("data", "needle"), [
    (b"\xff\xfe" + BASE.encode(), "not UTF-8 text (byte 0xff at offset 0)"),
    (BASE.encode("utf-16"), "not UTF-8 text"),
    (BASE.replace("#", "# \xe9").encode("latin-1"), "not UTF-8 text (byte 0xe9"),
    (("x = " + "[" * 100_000 + "]" * 100_000 + "\n").encode(), "nested too deeply"),
    (b"# " + b"x" * (1 << 20), "expected at most 1,048,576"),
])
def test_file_level_problems_are_one_line_errors(data, needle, tmp_path):
    from sim.scenario import load_scenario

    path = tmp_path / "f.toml"
    path.write_bytes(data)
    with pytest.raises(ConfigError) as info:
        load_scenario(path)
    assert str(info.value).startswith(f"{path}: ") and needle in str(info.value)


def test_a_directory_is_not_a_missing_file(tmp_path, capsys):
    from sim.scenario import load_scenario

    folder = tmp_path / "dir.toml"
    folder.mkdir()
    with pytest.raises(ConfigError, match="is a directory"):
        load_scenario(folder)
    assert main(["simulate", str(folder), "--no-plots"]) == 2
    err = capsys.readouterr().err
    assert "is a directory" in err and "not found" not in err and err.count("\n") == 1


def test_a_device_is_not_read(tmp_path):
    from sim.scenario import load_scenario

    with pytest.raises(ConfigError, match=r"^/dev/zero: not a regular file"):
        load_scenario("/dev/zero")


def test_many_agent_tables_are_refused_before_they_are_built():
    one = '[[agent]]\nkind="boat"\nposition=[0.0,0.0,0.0]\nweight=1.0\n'
    with pytest.raises(ConfigError, match=r"^big: agent: got '10000 tables', expected at most 64"):
        loads(one * 10_000, source="big")


def test_a_long_value_quoted_by_another_layer_is_abbreviated():
    text = BASE + '\n[network]\nresend = "' + "y" * 150 + '"\n'
    with pytest.raises(ConfigError) as info:
        loads(text, source="n.toml")
    message = str(info.value)
    assert message.startswith("n.toml: network.resend: got 'yyy") and len(message) < 200
    assert message.endswith("expected one of none, ack")


def test_python_api_applies_the_same_limits():
    s = builtin("wind")
    for changes, key in (({"eta": 1e300}, "eta"), ({"dt": True}, "dt"),
                         ({"duration": 0.01}, "duration"), ({"substeps": 10**30}, "substeps"),
                         ({"agents": s.agents[:1]}, "agent"), ({"platform_height": -1.0},
                                                               "platform_height")):
        with pytest.raises(ConfigError, match=f"^{key}: "):
            s.replace(**changes)
