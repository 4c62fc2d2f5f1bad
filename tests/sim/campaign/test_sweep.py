"""Sweeps: parameter paths and values, derived scenarios validated up front, seeds, the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from ltv_mpc import ConfigError
from sim.campaign import SerialExecutor, load_campaign, parse_param, run_sweep
from sim.campaign.sweep import (
    apply_param,
    parse_values,
    random_sources,
    seeded,
    sweep_items,
    sweep_points,
)
from sim.cli import main
from sim.scenario import GustSpec, builtin


def test_values_are_inclusive_ranges_or_lists():
    assert parse_values("p", "0:12:1") == tuple(range(13))
    assert parse_values("p", "0:1:0.25") == (0.0, 0.25, 0.5, 0.75, 1.0)
    assert parse_values("p", "0.05,0.1,0.2") == (0.05, 0.1, 0.2)
    assert parse_values("p", "ellipsoid,none") == ("ellipsoid", "none")
    for bad in ("1:0:1", "0:1:0", "0:1", "a:b:c", "1,,2"):
        with pytest.raises(ConfigError, match="--param p"):
            parse_values("p", bad)


def test_a_number_for_a_vector_is_its_magnitude_along_the_file_direction():
    s = builtin("wind")  # acceleration (0, 8, 0) on the quadcopter
    for value in (0, 3, 12.5):
        w = apply_param(s, "wind.acceleration", value).winds[0]
        assert np.allclose(w.acceleration, (0.0, value, 0.0))
    assert apply_param(s, "wind[0].stop", 3.0).winds[0].stop == 3.0
    assert apply_param(s, "epsilon", 0.05).epsilon == 0.05
    t = apply_param(apply_param(s, "network.loss", 0.2), "network.resend", "ack")
    assert (t.network.loss, t.network.resend) == (0.2, "ack")
    assert apply_param(s, "agent[0].position", 10.0).agents[0].position[2] == pytest.approx(
        10.0 * 5.0 / math.sqrt(16 + 4 + 25))


@pytest.mark.parametrize(("param", "match"), [
    ("wind.acclaration=1", "unknown field 'acclaration'"),
    ("windd.acceleration=1", "unknown field 'windd'"),
    ("wind[3].start=1", "has 1 \\[\\[wind\\]\\] tables"),
    ("gust.std=1", "no \\[\\[gust\\]\\] table"),
    ("network.loss=1.5", "network.loss"),
    ("terminal=cone", "terminal"),
    ("faults.every=2", "not set in the scenario"),
    ("epsilon=big", "a number"),
    ("network=1", "a table"),
    ("agent[1].weight=3", "weight")])
def test_a_bad_param_is_a_one_line_error_naming_it(param, match):
    p = parse_param(param)
    with pytest.raises(ConfigError, match=match) as info:
        sweep_points(builtin("wind"), [p])
    assert "\n" not in str(info.value) and str(info.value).startswith("--param")


def test_seeds_offset_every_random_source_and_nothing_else():
    s = builtin("wind").replace(gusts=(GustSpec(agent=0, start=0.0, stop=2.0,
                                                std=(1.0, 1.0, 0.0), seed=4),))
    t = seeded(s, 3)
    assert (t.network.seed, t.gusts[0].seed) == (3, 7)
    assert t.replace(network=s.network, gusts=s.gusts) == s
    assert random_sources(builtin("wind")) == ()
    assert random_sources(s) == ("gusts",)
    assert random_sources(apply_param(s, "network.loss", 0.1)) == ("network", "gusts")


def test_items_are_the_grid_times_the_seeds():
    params = [parse_param("epsilon=0.1,0.2"), parse_param("network.loss=0,0.3")]
    items = sweep_items(builtin("wind"), params, [0, 1, 2])
    assert [it.run for it in items] == list(range(12))
    assert [(it.columns["epsilon"], it.columns["network.loss"], it.seed) for it in items[:4]] \
        == [(0.1, 0.0, 0), (0.1, 0.0, 1), (0.1, 0.0, 2), (0.1, 0.3, 0)]
    assert items[5].scenario.network.loss == 0.3 and items[5].scenario.network.seed == 2


def test_sweep_command_rejects_a_bad_param_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", "wind", "--param", "wind.acclaration=0:12:1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("ltv-mpc: error: --param wind.acclaration")
    assert not out.exists()
    assert main(["sweep", "wind", "--param", "epsilon"]) == 2
    assert main(["sweep", "wind"]) == 2


@pytest.mark.slow
def test_a_wind_sweep_lands_without_wind_and_renegotiates_more_with_it(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["sweep", "wind", "--param", "wind.acceleration=0,8", "--param",
                 "duration=12", "--workers", "1", "--out", str(out), "--quiet",
                 "--json", "-"]) == 0
    captured = capsys.readouterr()
    table = json.loads(captured.out)["table"]
    assert captured.err == ""
    calm, windy = table
    assert (calm["wind.acceleration"], windy["wind.acceleration"]) == (0, 8)
    assert calm["landing_rate"] == 1.0 and calm["all_qps_solved"] == 1.0
    assert windy["theta_updates"] > calm["theta_updates"]  # the wind pushes theta around
    # event-triggered: fewer messages than the periodic baseline, more with wind
    assert 0 <= calm["message_ratio"] < windy["message_ratio"] < 1
    assert (out / "sweep.png").is_file() and len(load_campaign(out)) == 2
    again = run_sweep(builtin("wind"), [parse_param("wind.acceleration=0,8"),
                                        parse_param("duration=12")], [0], out_dir=out,
                      resume=True, executor=SerialExecutor())
    assert again.recomputed == 0 and again.table == table


@pytest.mark.slow
def test_sweep_resume_sets_a_truncated_part_aside_and_computes_its_runs_again(tmp_path,
                                                                              capsys):
    out = tmp_path / "s"
    argv = ["--workers", "1", "--quiet", "--no-plots", "--json", "-"]
    assert main(["sweep", "nominal", "--param", "duration=4,5", "--out", str(out), *argv]) == 0
    table = json.loads(capsys.readouterr().out)["table"]
    assert [p["landing_rate"] for p in table] == [1.0, 1.0]
    part = out / "rows" / "part-000000.parquet"
    part.write_bytes(part.read_bytes()[:-8])
    assert main(["sweep", "--resume", str(out), *argv]) == 0
    captured = capsys.readouterr()
    assert captured.err == ("ltv-mpc: note: rows/.damaged-part-000000.parquet was damaged: set "
                            "aside, its runs computed again\n")
    def untimed(points):
        return [{k: v for k, v in p.items() if k != "worst_step_ms"} for p in points]

    # the recomputed runs are the runs they were (seeded), step times aside
    assert untimed(json.loads(captured.out)["table"]) == untimed(table)
    assert len(load_campaign(out)) == 2
    (out / "store.json").write_text(json.dumps({"kind": "campaign", "config": {},
                                                "columns": {"run": "int64", "seed": "int64"}}))
    assert main(["sweep", "--resume", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == "ltv-mpc: error: resume: the store holds a 'campaign', expected a sweep\n"


def test_the_printed_table_counts_runs_where_the_json_has_shares():
    """People read ``landed 2/3``; the JSON table keeps the shares (``landing_rate``)."""
    from sim.cli.sweep import counted

    table = [{"epsilon": 0.1, "runs": 3, "landing_rate": 2 / 3, "rendezvous_rate": 1.0,
              "all_qps_solved": 0.0, "theta_updates": 4.5},
             {"epsilon": 0.2, "runs": 0, "landing_rate": float("nan"),
              "rendezvous_rate": float("nan"), "all_qps_solved": float("nan"),
              "theta_updates": float("nan")}]
    first, empty = counted(table)
    assert first == {"epsilon": 0.1, "runs": 3, "landed": "2/3", "rendezvous": "3/3",
                     "all QPs solved": "0/3", "theta_updates": 4.5}
    assert empty["landed"] == "no runs" and table[0]["landing_rate"] == 2 / 3
