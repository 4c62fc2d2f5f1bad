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
    first_hold = '{"name": "first hold after 2", "solver": "osqp_ipm", "settings": ' \
        '{"ipm_hold_after_setup": 2}}'
    assert campaign_tail.main(["--runs", "6", "--backends", "osqp_ipm,osqp",
                               "--candidate", first_hold, "--json", str(out)]) == 0
    record = json.loads(out.read_text())
    config = CampaignConfig(runs=6, seed=0)
    kept = [k for k in range(6) if (s := draw_scenario(config, k)).winds and s.faults is None]
    assert [r["run"] for r in record["rows"]] == kept
    for row in record["rows"]:
        for backend in ("osqp_ipm", "osqp", "first hold after 2"):
            stats = row[backend]["landers"]
            assert stats and all(x["median"] <= x["p99"] <= x["max"] for x in stats)
    assert [s["backend"] for s in record["summaries"]] == ["osqp_ipm", "osqp",
                                                          "first hold after 2"]
    assert "--candidate '" in record["command"] and "ipm_hold_after_setup" in record["command"]
    assert all(s["runs"] == len(kept) for s in record["summaries"])
    assert "osqp_ipm" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "flag"), [(["--runs", "0"], "--runs"),
                                            (["--runs", "1"], "--runs"),
                                            (["--backends", "nosuch"], "--backends"),
                                            (["--seed", "-1"], "--seed"),
                                            (["--candidate", "{"], "--candidate"),
                                            (["--candidate", '{"name": "x"}'], "--candidate"),
                                            (["--candidate", '{"solver": "nosuch"}'],
                                             "--candidate: solver"),
                                            (["--candidate", '{"solver": "osqp", '
                                                             '"settings": 3}'],
                                             "--candidate: settings"),
                                            (["--backends", "osqp", "--candidate",
                                              '{"name": "osqp", "solver": "osqp"}'],
                                             "--candidate"),
                                            (["--candidate", '{"solver": "osqp", '
                                                             '"settings": []}'],
                                             "--candidate: settings"),
                                            (["--candidate", '{"name": "run", '
                                                             '"solver": "osqp"}'],
                                             "--candidate: name"),
                                            (["--candidate", '{"solver": "osqp_ipm", "settings":'
                                                             ' {"ipm_hold_after_setup": 0}}'],
                                             "--candidate: solver_settings["
                                             "'ipm_hold_after_setup']"),
                                            # OSQP's own keys are checked at its set-up
                                            (["--runs", "3", "--backends", "osqp", "--candidate",
                                              '{"solver": "osqp", "settings": {"eps_rell": 1}}'],
                                             "--candidate: solver_settings key: got 'eps_rell'")])
def test_bad_flags_are_one_line_errors(argv, flag, capsys):
    assert campaign_tail.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"python -m benchmarks.campaign_tail: {flag}") and "\n" not in err


def test_render_writes_the_saved_summaries_into_the_marked_block(tmp_path):
    """The page's block is what the saved record renders to: each backend's medians and its
    median's ratio to the first backend's, computed from the record (none typed)."""
    summary = {"runs": 2, "landers": 2, "worst_of_max": 3.0, "share_max_within": 0.5,
               "share_p99_within": 1.0, "landed": 2, "fallback_steps": 0}
    record = {"command": "python -m benchmarks.campaign_tail --runs 4", "seed": 0, "drawn": 4,
              "load_average": [0.5, 0.5, 0.5], "rows": [],
              "summaries": [{**summary, "backend": "osqp",
                             "median_of": {"median": 0.25, "p99": 2.0, "max": 2.5}},
                            {**summary, "backend": "osqp_ipm",
                             "median_of": {"median": 0.275, "p99": 1.2, "max": 1.3}}]}
    saved, page = tmp_path / "ct.json", tmp_path / "page.md"
    saved.write_text(json.dumps(record))
    page.write_text(f"before\n{campaign_tail.BEGIN}\nold\n{campaign_tail.END}\nafter\n")
    assert campaign_tail.main(["--render", str(saved), str(page)]) == 0
    text = page.read_text()
    assert "old" not in text and text.startswith("before\n") and text.endswith("after\n")
    assert "`osqp_ipm`: 0.275 / 1.20 / 1.30 ms (median 1.10x `osqp`'s)" in text
    assert "max <= 2.5 ms in 50 % of the runs" in text
    damaged = tmp_path / "bad.json"
    damaged.write_text("{}")
    assert campaign_tail.main(["--render", str(damaged), str(page)]) == 2
