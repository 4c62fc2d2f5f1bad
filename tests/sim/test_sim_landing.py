"""The descent guard (``[landing]``, :mod:`sim.landing`): physics of the landing, go-around,
touchdown classification, the ``[landing]`` table, and the paper's scenarios unchanged."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ltv_mpc import MPC
from ltv_mpc.errors import ConfigError, DimensionError
from ltv_mpc.models.quadcopter import Quadcopter
from sim.channel import NetworkConfig
from sim.landing import (
    AGREEMENT_TOLERANCE,
    LandingConfig,
    classify_touchdown,
    climb_rate_index,
    height_index,
)
from sim.runner import RunResult, run_scenario
from sim.scenario import builtin, dumps, loads

#: The paper's three scenarios on main before the guard (commit a12cbd9): theta updates,
#: messages, rendezvous and touchdown times (s), landing offset (m), final theta (m).
PAPER = {
    "nominal": (0, 0, 3.3, 3.5, 0.045196757676162554,
                (-0.6666666666666666, -0.3333333333333333, 0.0)),
    "wind": (22, 22, 6.6, 6.7, 0.005266578297458576,
             (-1.1720908738581282, 0.029416876021770566, 0.0)),
    "wind-no-terminal": (24, 24, 6.7, 6.8, 0.003906559345173432,
                         (-0.9087559863469332, -0.4382027769798097, 0.0)),
}

#: A short case: the quadcopter 2 m up, 0.45 m from the boat, which sits still.
SHORT = """
name = "short"
duration = {duration}
[[agent]]
kind = "quadcopter"
position = [0.4, 0.2, 2.0]
weight = 0.6666666666666666
Q = [30.0, 30.0, 6.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
R = [1.0, 1.0, 1.0, 1.0]
[[agent]]
kind = "boat"
position = [0.0, 0.0, 0.0]
weight = 1.3333333333333333
Q = [5.0, 5.0, 1.0, 1.0, 1.0, 1.0]
R = [1.0, 1.0, 1.0]
"""


def _short(duration: float, extra: str = "") -> RunResult:
    return run_scenario(loads(SHORT.format(duration=duration) + extra))


def _outside_capture_heights(result: RunResult) -> np.ndarray:
    """Heights of the lander (agent 0) at the samples where its pad (agent 1) is farther than
    the capture radius, from the trajectories (not from the summary)."""
    a, s = result.arrays, result.scenario
    q = s.agents[0].model()
    b = s.agents[1].model()
    yq = a["agent0_x"] @ q.C.T
    yb = a["agent1_x"] @ b.C.T
    far = np.linalg.norm(yq[:, :2] - yb[:, :2], axis=1) > s.landing.capture_radius
    return yq[far, 2]


@pytest.mark.parametrize("name", sorted(PAPER))
def test_paper_scenarios_in_direct_mode_are_unchanged(name: str) -> None:
    scenario = builtin(name)
    assert scenario.landing.mode == "direct"
    # OSQP's reference values: the final theta follows every digit of the QPs' solutions
    # (OSQP at eps_rel 1e-6 moves it by 0.16 m in wind); the default backend's run is checked
    # in tests/sim/test_paper_regression.py
    s = run_scenario(scenario, solver="osqp").summary
    updates, messages, t_rv, t_td, offset, theta = PAPER[name]
    assert s["theta_updates"] == updates
    assert s["messages_sent"] == messages
    assert s["rendezvous_time"] == pytest.approx(t_rv, abs=1e-9)
    assert s["touchdown_time"] == pytest.approx(t_td, abs=1e-9)
    assert s["landed"] and s["outcome"] == "landed"
    # the issue allows the QP changes of item 3 to move the last digits: 2 mm
    assert s["landing_offset_xy"] == pytest.approx(offset, abs=2e-3)
    np.testing.assert_allclose(s["theta_final"], theta, atol=2e-3)


def test_wind_boat_lands_on_the_platform_after_rendezvous_and_never_low_outside() -> None:
    result = run_scenario(builtin("wind-boat"))
    s = result.summary
    lander = s["landers"][0]
    assert s["rendezvous"] and s["landed"]
    assert lander["outcome"] == "landed"
    assert s["touchdown_time"] > s["rendezvous_time"]
    assert lander["pad_offset_xy"] <= 0.5 * result.scenario.platform_size
    assert lander["touchdown_speed"] <= result.scenario.landing.max_touchdown_speed
    assert s["touchdowns_off_platform"] == 0 and s["min_lander_separation_m"] is None
    # the guard: outside the capture radius never below deck + safe_height (the hard bound
    # holds on the QP's linear prediction; the plant follows within 1e-3 m)
    floor = result.scenario.platform_height + result.scenario.landing.safe_height
    heights = _outside_capture_heights(result)
    assert heights.size > 0 and heights.min() >= floor - 1e-3
    assert lander["min_height_outside_capture_m"] == pytest.approx(heights.min())


def test_wind_boat_without_the_guard_touches_down_in_the_water() -> None:
    s = run_scenario(builtin("wind-boat").replace(landing=LandingConfig(mode="direct"))).summary
    assert s["outcome"] == "off_platform" and not s["landed"]
    assert not s["rendezvous"]
    assert s["landing_offset_xy"] > 1.0
    assert s["touchdowns_off_platform"] == 1


def test_nominal_guarded_hovers_until_rendezvous_then_lands_softly() -> None:
    result = run_scenario(builtin("nominal-guarded"))
    s = result.summary
    assert s["landed"] and s["touchdown_time"] > s["rendezvous_time"]
    a = result.arrays
    z = a["agent0_x"][:, 2]
    k_rv = round(s["rendezvous_time"] / result.scenario.dt)
    floor = result.scenario.platform_height + result.scenario.landing.safe_height
    assert z[:k_rv + 1].min() >= floor - 1e-3  # no descent below the hover point before
    assert s["touchdown_speed"] <= result.scenario.landing.max_touchdown_speed
    assert _outside_capture_heights(result).min() >= floor - 1e-3


def test_downdraft_in_the_final_descent_is_a_hard_landing() -> None:
    calm = _short(6.0).summary
    assert calm["outcome"] == "landed"
    assert calm["touchdown_speed"] <= 1.0
    t_descent = calm["rendezvous_time"] + 0.7
    wind = (f"[[wind]]\nagent = 0\nstart = {t_descent:.1f}\nstop = 6.0\n"
            "acceleration = [0.0, 0.0, -4.0]\n")
    s = _short(6.0, wind).summary
    lander = s["landers"][0]
    assert lander["outcome"] == "hard_landing" and not s["landed"]
    assert lander["touchdown_speed"] > 1.0
    assert lander["pad_offset_xy"] <= 0.5  # on the deck: the speed alone makes it hard
    assert "hard landing" in s["failure_reason"]


def test_a_platform_pushed_away_during_the_descent_makes_the_lander_go_around() -> None:
    calm = _short(6.0).summary
    t_push = calm["rendezvous_time"] + 0.5
    push = (f"[[wind]]\nagent = 1\nstart = {t_push:.1f}\nstop = {t_push + 1.0:.1f}\n"
            "acceleration = [3.0, 0.0, 0.0]\n")
    result = _short(12.0, push)
    s, a = result.summary, result.arrays
    lander = s["landers"][0]
    assert lander["go_arounds"] >= 1
    t_go = s["go_around_times"][0]
    assert t_push <= t_go <= t_push + 1.0
    t = a["t"]
    k_go = int(np.argmin(np.abs(t - t_go)))
    assert a["negotiating"][k_go]  # the group negotiates again
    z = a["agent0_x"][:, 2]
    floor = result.scenario.platform_height + result.scenario.landing.safe_height
    assert z[k_go:].max() >= floor - 1e-2  # back up to the safe height
    assert lander["outcome"] == "landed"  # and then down on the deck, not in the water
    assert s["rendezvous_time"] > t_go
    assert lander["pad_offset_xy"] <= 0.5


def test_touchdown_classification() -> None:
    cfg = LandingConfig()
    assert classify_touchdown(on_deck=True, speed=0.5, config=cfg) == "landed"
    assert classify_touchdown(on_deck=True, speed=1.5, config=cfg) == "hard_landing"
    assert classify_touchdown(on_deck=False, speed=0.1, config=cfg) == "off_platform"
    assert AGREEMENT_TOLERANCE > 0


def test_height_and_climb_rate_come_from_the_model() -> None:
    m = Quadcopter()
    z, vz = height_index(m), climb_rate_index(m)
    assert z is not None and vz is not None
    assert m.C[2, z] == 1.0
    assert m.state_names[z] == "pz" and m.state_names[vz] == "vz"


def test_landing_table_parses_validates_and_round_trips() -> None:
    base = SHORT.format(duration=5.0)
    assert loads(base).landing == LandingConfig()
    assert loads(base).landing.mode == "guarded"
    s = loads(base + '[landing]\nmode = "direct"\nsafe_height = 2.0\n')
    assert s.landing == LandingConfig(mode="direct", safe_height=2.0)
    assert loads(dumps(s)).landing == s.landing
    for table, key in (('mode = "glide"', "landing.mode"), ("safe_height = -1.0",
                                                            "landing.safe_height"),
                       ("capture_radius = 0.0", "landing.capture_radius"),
                       ("max_touchdown_speed = true", "landing.max_touchdown_speed"),
                       ("height = 1.0", "height")):
        with pytest.raises(ConfigError) as info:
            loads(base + "[landing]\n" + table + "\n")
        message = str(info.value)
        assert key in message and "\n" not in message


def test_mpc_state_lower_bound_override_holds_on_the_plan() -> None:
    """The interim hard ``x_lower`` of :meth:`MPC.solve` on a component the model leaves
    unbounded (the height): on Clarabel (interior point, tight tolerance) it holds to 1e-6."""
    m = Quadcopter()
    x0 = np.zeros(m.nx)
    x0[2] = 3.0
    theta = np.zeros(3)
    free = MPC(m, horizon=3.0, dt=0.1, Q=np.ones(m.nx), R=np.ones(m.nu), terminal="none")
    plan = free.solve(x0, theta)
    assert plan.states[1:, 2].min() < 2.0
    lo = np.full(m.nx, np.nan)
    lo[2] = 2.0
    bounded = MPC(m, horizon=3.0, dt=0.1, Q=np.ones(m.nx), R=np.ones(m.nu), terminal="none",
                  solver="clarabel")
    for _ in range(3):
        plan = bounded.solve(x0, theta, x_lower=lo)
        assert not plan.fallback
        assert plan.states[1:, 2].min() >= 2.0 - 1e-6
        assert plan.states[1:, 2].min() <= 2.0 + 1e-3  # active: it wants to go lower
        # NaN keeps the model's bound: |vz| <= vz_max
        assert plan.states[1:, 5].min() >= m.x_lower[5] - 1e-6
        x0 = plan.states[1]
    with pytest.raises(DimensionError):
        bounded.solve(x0, theta, x_lower=np.zeros(3))


def _far_lossy(resend: str) -> RunResult:
    """The far start under heavy loss (loss 0.9, delay 5, duplicate 0.5), guarded."""
    base = builtin("nominal-guarded")
    q, b = base.agents
    return run_scenario(base.replace(
        name="far-lossy", agents=(dataclasses.replace(q, position=(12.0, -8.0, 6.0)),
                                  dataclasses.replace(b, position=(-6.0, 5.0, 0.0))),
        network=NetworkConfig(loss=0.9, delay_steps=5, duplicate=0.5, resend=resend)))


def test_rendezvous_needs_agreement_under_heavy_loss() -> None:
    # lost updates leave the copies of theta apart while both agents meet their own stopping
    # condition: not a rendezvous; the newest version is broadcast again until they agree, and
    # only then does the lander come down (on the deck)
    result = _far_lossy("none")
    a, s = result.arrays, result.summary
    both_stopped = a["agent0_stop_met"] & a["agent1_stop_met"]
    assert np.any(both_stopped & (a["theta_disagreement"] > 0.1))
    assert s["messages_resent"] > 0
    assert s["rendezvous"] and s["outcome"] == "landed"
    k_rv = round(s["rendezvous_time"] / result.scenario.dt)
    assert a["theta_disagreement"][k_rv] <= AGREEMENT_TOLERANCE
    assert s["touchdown_time"] > s["rendezvous_time"]
    assert s["touchdowns_off_platform"] == 0


@pytest.mark.parametrize("name", ["nominal", "nominal-guarded"])
def test_a_raised_deck_is_reached_after_rendezvous_and_landed_on(name: str) -> None:
    """``platform_height = 0.5``: theta lies on the deck plane, 0.5 m above the boat's output
    plane (the water); the boat's trigger and stopping condition compare its output with the
    point it can hold (``C H_x theta``), so it stops, the team meets rendezvous, and the
    quadcopter lands on the raised deck, at its height, after rendezvous."""
    deck = 0.5
    result = run_scenario(builtin(name).replace(platform_height=deck))
    s = result.summary
    assert s["rendezvous"] and s["landed"] and s["outcome"] == "landed"
    assert s["touchdown_time"] > s["rendezvous_time"]
    assert s["touchdowns_off_platform"] == 0
    assert s["theta_final"][2] == pytest.approx(deck)
    assert s["landing_offset_xy"] <= 0.5 * result.scenario.platform_size
    # the boat, on the water, meets its stopping condition: within epsilon of theta's xy
    k_rv = round(s["rendezvous_time"] / result.scenario.dt)
    boat_xy = result.arrays["agent1_x"][k_rv, :2]
    assert np.linalg.norm(boat_xy - np.asarray(s["theta_final"][:2])) <= result.scenario.epsilon
    # the lander touches down at the deck's height, and is never below it before
    z = result.arrays["agent0_x"][:, 2]
    k_td = round(s["touchdown_time"] / result.scenario.dt)
    assert abs(z[k_td] - deck) <= result.scenario.landing_tolerance
    assert z[:k_td].min() > deck + result.scenario.landing_tolerance
