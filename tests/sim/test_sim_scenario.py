"""Scenario TOML: built-ins, round trip, strict validation with one-line errors."""

import pytest

from ltv_mpc import ConfigError
from sim.scenario import builtin, builtin_names, dumps, load_scenario, loads

MINIMAL = """
[[agent]]
kind = "quadcopter"
position = [4.0, 2.0, 5.0]
weight = 0.5
[[agent]]
kind = "boat"
position = [-3.0, -1.5, 0.0]
weight = 1.5
"""


def test_builtins_exist():
    assert {"nominal", "wind", "wind-no-terminal"} <= set(builtin_names())
    wind = builtin("wind")
    assert wind.terminal == "ellipsoid" and builtin("wind-no-terminal").terminal == "none"
    assert wind.winds[0].start == 0.5 and wind.winds[0].stop == 2.0
    assert wind.winds[0].acceleration[1] > 0


@pytest.mark.parametrize("name", ["nominal", "wind", "wind-no-terminal"])
def test_show_output_round_trips(name):
    scenario = builtin(name)
    assert loads(dumps(scenario)) == scenario


def test_round_trip_of_every_optional_table(tmp_path):
    text = MINIMAL + """
[[wind]]
agent = 0
start = 0.5
stop = 2.0
acceleration = [0.0, 4.0, 0.0]
[[gust]]
agent = 1
start = 0.0
stop = 3.0
std = [0.5, 0.5, 0.0]
seed = 4
[network]
delay_steps = 1
loss = 0.1
"""
    path = tmp_path / "case.toml"
    path.write_text(text)
    scenario = load_scenario(path)
    assert scenario.name == "case"
    assert loads(dumps(scenario)) == scenario
    assert scenario.network.delay_steps == 1


@pytest.mark.parametrize(("patch", "key"), [
    ("colour = 'red'\n", "colour"),
    ("dt = 'fast'\n", "dt"),
    ("horizon = 3.05\n", "horizon"),
    ("mode = 'random'\n", "mode"),
    ("terminal = 'box'\n", "terminal"),
    ("alpha_policy = 'x'\n", "alpha_policy"),
    ("[network]\nlatency = 3\n", "network.latency"),
])
def test_bad_top_level_key_names_the_key(patch, key):
    with pytest.raises(ConfigError) as info:
        loads(patch + MINIMAL, source="bad.toml")
    message = str(info.value)
    assert "\n" not in message and key in message and message.startswith("bad.toml: ")


@pytest.mark.parametrize(("old", "new", "key"), [
    ('kind = "boat"', 'kind = "car"', "agent[1].kind"),
    ("weight = 1.5", "weight = 1.5\nspeed = 3", "agent[1].speed"),
    ("position = [-3.0, -1.5, 0.0]", "position = [-3.0, -1.5, 1.0]", "agent[1].position"),
    ("position = [4.0, 2.0, 5.0]", "position = [4.0, 2.0]", "agent[0].position"),
    ("weight = 1.5", "weight = 2.5", "weight"),
    ("weight = 0.5\n", "", "agent[0].weight"),
])
def test_bad_agent_entry_names_the_key(old, new, key):
    with pytest.raises(ConfigError, match=key.replace("[", r"\[").replace("]", r"\]")):
        loads(MINIMAL.replace(old, new, 1))


def test_bad_wind_agent_and_toml_syntax():
    with pytest.raises(ConfigError, match=r"wind\[0\].agent"):
        loads(MINIMAL + "[[wind]]\nagent = 5\nstart = 0.0\nstop = 1.0\n"
              "acceleration = [0.0, 1.0, 0.0]\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        loads("duration = = 3")


def test_missing_file_and_unknown_builtin(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_scenario(tmp_path / "nope.toml")
    with pytest.raises(ConfigError, match="nominal"):
        load_scenario("no-such-scenario")
