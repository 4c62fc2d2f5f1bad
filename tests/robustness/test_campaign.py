"""Seeded campaigns: draws, executors, a small soak that never raises, interrupted campaigns."""

import csv
import json
import math

import pytest

from ltv_mpc import ConfigError
from sim.campaign import (
    CSV_COLUMNS,
    CampaignConfig,
    ProcessExecutor,
    SerialExecutor,
    draw_scenario,
    run_campaign,
)
from sim.cli import main
from sim.scenario import load_scenario


def test_draws_are_seeded_per_run_and_inside_the_stated_box():
    config = CampaignConfig(runs=50, seed=7, max_wind=5.0, max_loss=0.2)
    assert draw_scenario(config, 3) == draw_scenario(CampaignConfig(runs=4, seed=7,
                                                                    max_wind=5.0,
                                                                    max_loss=0.2), 3)
    assert draw_scenario(config, 3) != draw_scenario(CampaignConfig(runs=50, seed=8), 3)
    for i in range(50):
        s = draw_scenario(config, i)
        x, y, z = s.agents[0].position
        assert -6 <= x <= 6 and -6 <= y <= 6 and 2 <= z <= 8
        assert all(math.hypot(*w.acceleration[:2]) <= 5.0 for w in s.winds)
        assert 0 <= s.network.loss <= 0.2 and 0 <= s.network.delay_steps <= 2


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"runs": 0}, "runs"), ({"runs": 2, "max_loss": 1.0}, "max_loss"),
    ({"runs": 2, "quad_box": (1.0, 0.0, 0, 1, 0, 1)}, "quad_box"),
    ({"runs": 2, "resend": "tcp"}, "network.resend")])
def test_campaign_config_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        CampaignConfig(**kwargs)


def test_process_executor_runs_on_two_workers_and_reports_failures():
    results = dict(ProcessExecutor(2).map_unordered(math.sqrt, [4.0, -1.0, 9.0]))
    assert results[0] == 2.0 and results[2] == 3.0 and isinstance(results[1], ValueError)
    assert dict(SerialExecutor().map_unordered(math.sqrt, [-1.0]))[0].args


@pytest.mark.slow
def test_small_campaign_never_raises_and_every_failure_has_a_reason(tmp_path):
    config = CampaignConfig(runs=20, seed=11, duration=12.0)
    result = run_campaign(config, out_dir=tmp_path, executor=SerialExecutor())
    rows = result.rows
    assert [r["run"] for r in rows] == list(range(20))
    assert not [r for r in rows if str(r["reason"]).startswith("error")]
    assert all(r["reason"] for r in rows if not r["landed"])
    assert all(r["reason"] is None for r in rows if r["landed"])
    assert result.summary["complete"] and result.summary["runs_done"] == 20
    assert result.summary["landed"] >= 15  # measured: see docs/robustness.md
    with (tmp_path / "campaign.csv").open() as f:
        written = list(csv.DictReader(f))
    assert len(written) == 20 and list(written[0]) == list(CSV_COLUMNS)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is True and summary["landed"] == result.summary["landed"]
    assert load_scenario(tmp_path / "scenarios" / "run-0004.toml") == draw_scenario(config, 4)


class _Interrupted:
    name = "interrupted"

    def map_unordered(self, fn, items):
        for i, item in enumerate(items):
            if i == 2:
                raise KeyboardInterrupt
            yield i, {**dict.fromkeys(CSV_COLUMNS), "run": item[0], "landed": True}


def test_interrupted_campaign_keeps_the_completed_rows(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        run_campaign(CampaignConfig(runs=5), out_dir=tmp_path, executor=_Interrupted())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is False and summary["runs_done"] == 2
    assert len((tmp_path / "campaign.csv").read_text().splitlines()) == 3


@pytest.mark.slow
def test_campaign_command(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", "--runs", "2", "--seed", "3", "--workers", "1", "--duration", "4",
                 "--out", str(out)]) == 0
    assert "campaign seed 3:" in capsys.readouterr().out
    assert (out / "campaign.csv").is_file() and (out / "summary.json").is_file()
