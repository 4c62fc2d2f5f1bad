"""The disturbance envelope: agent names, the derived runs, the bisection, the docs page."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from ltv_mpc import ConfigError
from sim.campaign.envelope import (
    EnvelopeConfig,
    envelope_scenario,
    plot_envelope,
    render_markdown,
    resolve_agent,
    run_envelope,
)
from sim.campaign.runs import ROW_COLUMNS
from sim.cli import main
from sim.scenario import builtin

DOCS = Path(__file__).resolve().parents[3] / "docs"


def test_agents_are_named_by_index_or_kind_and_index_among_their_kind():
    s = builtin("wind")
    assert [resolve_agent(s, t) for t in ("quadcopter0", "boat0", "0", "1")] == [0, 1, 0, 1]
    for bad in ("boat1", "car0", "2", "quadcopter"):
        with pytest.raises(ConfigError, match="--agent"):
            resolve_agent(s, bad)


def test_each_run_has_one_constant_wind_over_the_file_window_and_a_seeded_gust():
    s = builtin("wind")  # its wind: 0.5 s to 2.0 s
    config = EnvelopeConfig(agents=(1,), gust_std=0.5)
    r = envelope_scenario(s, config, agent=1, terminal="none", direction=math.pi / 2,
                          magnitude=3.0, seed=4)
    (wind,) = r.winds
    assert (wind.agent, wind.start, wind.stop) == (1, 0.5, 2.0)
    assert np.allclose(wind.acceleration, (0.0, 3.0, 0.0))
    (gust,) = r.gusts
    assert (gust.agent, gust.seed, gust.std) == (1, 4, (0.5, 0.5, 0.0))
    assert r.terminal == "none" and r.network.seed == 4
    with pytest.raises(ConfigError, match="window"):
        envelope_scenario(builtin("nominal"), config, agent=0, terminal="none",
                          direction=0.0, magnitude=1.0, seed=0)


def _threshold(phi: float) -> float:
    return 5.0 + 3.0 * math.cos(phi)


class _Synthetic:
    """An executor that answers each run from its wind alone: lands below ``_threshold``,
    solves every QP below 7 m/s^2, and sends one more theta update above 2 m/s^2."""

    name = "synthetic"

    def __init__(self):
        self.runs = 0

    def map_unordered(self, fn, items):
        for i, item in enumerate(items):
            self.runs += 1
            a = np.asarray(item.scenario.winds[0].acceleration)
            m, phi = float(np.linalg.norm(a)), math.atan2(a[1], a[0])
            row = {**dict.fromkeys(ROW_COLUMNS), "run": item.run, "seed": item.seed,
                   "landed": m <= _threshold(phi), "feasible_all_steps": m < 7.0,
                   "theta_updates": 4 + (m > 2.0), "reason": None}
            yield i, (row, None)


def test_bisection_brackets_the_threshold_in_every_direction():
    config = EnvelopeConfig(agents=(0,), terminals=("none",), directions=8, seeds=2,
                            max_magnitude=16.0, tolerance=0.25)
    executor = _Synthetic()
    data = run_envelope(builtin("wind"), config, executor=executor)
    assert len(data["rows"]) == 8 and data["runs"] == executor.runs
    for row in data["rows"]:
        phi = math.radians(row["direction_deg"])
        limit = min(_threshold(phi), 7.0)
        assert row["magnitude"] <= limit <= row["first_failure"]
        assert row["first_failure"] - row["magnitude"] <= 0.25
        hi = row["first_failure"]
        expected = ["landing"] * (hi > _threshold(phi)) + ["qp"] * (hi >= 7.0)
        assert row["limited_by"] == "+".join(expected)
        assert row["renegotiation_lower"] <= 2.0 < row["renegotiation"]
    json.dumps(data)  # JSON-ready


def test_a_tolerated_upper_end_is_reported_as_capped():
    config = EnvelopeConfig(agents=(0,), terminals=("none",), directions=2, seeds=1,
                            max_magnitude=1.5, tolerance=0.25)
    data = run_envelope(builtin("wind"), config, executor=_Synthetic())
    assert all(r["capped"] and r["magnitude"] == 1.5 and r["first_failure"] is None
               and r["renegotiation"] is None for r in data["rows"])


@pytest.mark.slow
def test_envelope_command_on_the_boat(tmp_path, capsys):
    out = tmp_path / "e"
    assert main(["envelope", "wind", "--agent", "boat0", "--terminal", "none",
                 "--directions", "1", "--seeds", "1", "--gust-std", "0", "--max-magnitude",
                 "8", "--tolerance", "4", "--duration", "15", "--workers", "1", "--out",
                 str(out), "--quiet", "--json", "-"]) == 0
    data = json.loads(capsys.readouterr().out)
    (row,) = data["rows"]
    assert row["agent"] == "boat0" and data["seeds_vary"] == []
    evaluated = {e["magnitude"]: e for e in data["evaluations"] if e["direction_deg"] == 0}
    if row["first_failure"] is not None and row["first_failure"] > 0:
        assert not evaluated[row["first_failure"]]["ok"]
    if row["magnitude"] > 0:
        assert evaluated[row["magnitude"]]["ok"]
    assert (out / "envelope.json").is_file() and (out / "envelope.png").is_file()


def test_the_docs_page_is_generated_from_the_saved_json(tmp_path):
    data = json.loads((DOCS / "envelope" / "envelope.json").read_text())
    text = render_markdown(data, figure="envelope/envelope.png",
                           command=data["command"])
    assert (DOCS / "envelope.md").read_text() == text
    assert (DOCS / "envelope" / "envelope.png").is_file()
    assert plot_envelope(data, tmp_path / "e.png").stat().st_size > 0


@pytest.mark.parametrize(("flags", "message"), [
    (["--max-magnitude", "30"], "--max-magnitude: got 30.0, expected a positive number at most "
                                "20 m/s^2 (the largest wind a scenario accepts)"),
    (["--tolerance", "20"], "--tolerance: got 20.0, expected a positive number below "
                            "--max-magnitude = 16 m/s^2 (the width of the search range [0, 16])"),
    (["--max-magnitude", "4", "--tolerance", "4"], "--tolerance: got 4.0, expected a positive "
                                                   "number below --max-magnitude = 4 m/s^2"),
    (["--gust-std", "15"], "--gust-std: got 15.0, expected a non-negative number at most 14.14"),
    (["--gust-std", "nan"], "--gust-std: got nan, expected a non-negative number"),
    (["--landing-rate", "1.5"], "argument --landing-rate: got '1.5', expected a fraction in "
                                "(0, 1]"),
    (["--landing-rate", "0"], "argument --landing-rate: got '0', expected a fraction in (0, 1]"),
])
def test_envelope_search_flags_are_checked_up_front_naming_the_flag(tmp_path, capsys, flags,
                                                                    message):
    """A magnitude above the largest wind a scenario accepts failed deep in the first round,
    naming wind[0].acceleration; a tolerance as wide as the range [0, max] stopped the
    bisection at once and reported 0.00 m/s^2; --landing-rate 1 was accepted although its
    message said [0, 1)."""
    out = tmp_path / "e"
    assert main(["envelope", "wind", *flags, "--workers", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"ltv-mpc: error: {message}") and err.count("\n") == 1, err
    assert not out.exists()


def test_the_search_range_and_its_tolerance_are_consistent():
    from sim.cli import parser

    args = parser().parse_args(["envelope", "wind", "--landing-rate", "1"])
    assert args.landing_rate == 1.0  # every seed lands: the (0, 1] the message states
    EnvelopeConfig(agents=(0,), max_magnitude=20.0, tolerance=19.9, landing_rate=1.0)
    for kwargs, field in (({"max_magnitude": 20.5}, "max_magnitude"),
                          ({"max_magnitude": 1.5, "tolerance": 1.5}, "tolerance"),
                          ({"landing_rate": 0.0}, "landing_rate"),
                          ({"gust_std": 14.2}, "gust_std")):
        with pytest.raises(ConfigError, match=rf"^{field}: got "):
            EnvelopeConfig(agents=(0,), **kwargs)
