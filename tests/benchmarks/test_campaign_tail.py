"""``python -m benchmarks.campaign_tail``: the campaign's wind runs without faults, each backend
on the same runs, the lander's statistics per run; one-line errors. No timing is asserted."""

from __future__ import annotations

import json

import pytest

from benchmarks import campaign_tail
from sim.campaign import CampaignConfig
from sim.campaign.core import draw_scenario


def test_the_windy_fault_free_runs_are_run_on_every_backend(tmp_path, capsys):
    out = tmp_path / "ct.json"
    assert campaign_tail.main(["--runs", "6", "--backends", "osqp_ipm,osqp",
                               "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    config = CampaignConfig(runs=6, seed=0)
    kept = [k for k in range(6) if (s := draw_scenario(config, k)).winds and s.faults is None]
    assert [r["run"] for r in record["rows"]] == kept
    for row in record["rows"]:
        for backend in ("osqp_ipm", "osqp"):
            stats = row[backend]["landers"]
            assert stats and all(x["median"] <= x["p99"] <= x["max"] for x in stats)
    assert [s["backend"] for s in record["summaries"]] == ["osqp_ipm", "osqp"]
    assert all(s["runs"] == len(kept) for s in record["summaries"])
    assert "osqp_ipm" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "flag"), [(["--runs", "0"], "--runs"),
                                            (["--runs", "1"], "--runs"),
                                            (["--backends", "nosuch"], "--backends"),
                                            (["--seed", "-1"], "--seed")])
def test_bad_flags_are_one_line_errors(argv, flag, capsys):
    assert campaign_tail.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"python -m benchmarks.campaign_tail: {flag}") and "\n" not in err
