"""Seeded campaigns: draws, a small soak that never raises, kills and resumes, the command."""

import json
import math
import multiprocessing
import os
import signal
import time

import pytest

from ltv_mpc import ConfigError
from sim.campaign import (
    CSV_COLUMNS,
    TIMING_COLUMNS,
    CampaignConfig,
    SerialExecutor,
    draw_scenario,
    load_campaign,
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
    frame = load_campaign(tmp_path)
    assert list(frame.columns) == list(CSV_COLUMNS) and len(frame) == 20
    assert frame["landed"].sum() == result.summary["landed"]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is True and summary["landed"] == result.summary["landed"]
    failed = [r["run"] for r in rows if not r["landed"]]
    kept = tmp_path / "scenarios"
    assert sorted(p.name for p in kept.iterdir()) if kept.exists() else [
        f"run-{i:06d}.toml" for i in failed] == []
    if failed:
        i = failed[0]
        assert load_scenario(tmp_path / "scenarios" / f"run-{i:06d}.toml") == \
            draw_scenario(config, i)


class _Interrupted:
    name = "interrupted"

    def map_unordered(self, fn, items):
        for i, item in enumerate(items):
            if i == 2:
                raise KeyboardInterrupt
            yield i, ({**dict.fromkeys(CSV_COLUMNS), "run": item.run, "seed": item.seed,
                       "landed": True}, None)


def test_interrupted_campaign_keeps_the_completed_rows_and_resumes_the_rest(tmp_path):
    config = CampaignConfig(runs=5)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(config, out_dir=tmp_path, executor=_Interrupted())
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["complete"] is False and summary["runs_done"] == 2
    assert load_campaign(tmp_path)["run"].tolist() == [0, 1]
    with pytest.raises(ConfigError, match="another config"):
        run_campaign(CampaignConfig(runs=6), out_dir=tmp_path, resume=True,
                     executor=_Interrupted())
    with pytest.raises(ConfigError, match="resume"):
        run_campaign(config, out_dir=tmp_path, executor=_Interrupted())


def _campaign_child(out, config):
    run_campaign(config, out_dir=out, executor=SerialExecutor())


def _journaled(out):
    rows = out / "rows"
    return sum(p.read_text().count("\n") for p in rows.glob(".pending-*")) if rows.is_dir() \
        else 0


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING_COLUMNS} for r in rows]


@pytest.mark.slow
def test_a_campaign_killed_with_sigkill_resumes_to_the_rows_of_a_clean_run(tmp_path):
    config = CampaignConfig(runs=8, seed=5, duration=4.0)
    clean = run_campaign(config, out_dir=tmp_path / "clean", executor=SerialExecutor())
    killed = tmp_path / "killed"
    # a forked child inherits the compiled kernels (a spawned one would compile them again)
    child = multiprocessing.get_context("fork").Process(target=_campaign_child,
                                                        args=(killed, config))
    child.start()
    deadline = time.monotonic() + 120
    while _journaled(killed) < 3 and child.is_alive() and time.monotonic() < deadline:
        time.sleep(0.02)
    os.kill(child.pid, signal.SIGKILL)
    child.join()
    assert child.exitcode == -signal.SIGKILL
    kept = load_campaign(killed)
    assert 3 <= len(kept) < config.runs
    assert json.loads((killed / "summary.json").read_text())["complete"] is False
    resumed = run_campaign(config, out_dir=killed, executor=SerialExecutor(), resume=True)
    assert resumed.recomputed == config.runs - len(kept)
    assert resumed.summary["complete"] and resumed.summary["runs_recomputed"] == \
        resumed.recomputed
    assert _strip(resumed.rows) == _strip(clean.rows)
    again = run_campaign(config, out_dir=killed, executor=SerialExecutor(), resume=True)
    assert again.recomputed == 0


@pytest.mark.slow
def test_campaign_command_writes_a_store_and_resumes(tmp_path, capsys):
    out = tmp_path / "c"
    assert main(["campaign", "--runs", "2", "--seed", "3", "--workers", "1", "--duration", "4",
                 "--out", str(out), "--save-trajectories"]) == 0
    assert "campaign seed 3:" in capsys.readouterr().out
    for name in ("store.json", "summary.json", "campaign.csv", "trajectories/run-000001.npz"):
        assert (out / name).is_file(), name
    assert len(load_campaign(out)) == 2
    assert main(["campaign", "--resume", str(out), "--quiet", "--json", "-"]) == 0
    captured = capsys.readouterr()
    # JSON alone on stdout; the one human line goes to stderr (the command line's convention)
    assert json.loads(captured.out)["runs_recomputed"] == 0
    assert captured.err.count("\n") == 1 and "0 runs recomputed" in captured.err


def test_campaign_command_errors_are_one_line(tmp_path, capsys):
    assert main(["campaign", "--resume", str(tmp_path), "--runs", "3"]) == 2
    assert main(["campaign", "--seed", "1"]) == 2
    assert main(["campaign", "--resume", str(tmp_path / "none")]) == 2
    assert main(["campaign", "--runs", "2", "--executor", "serial", "--scheduler",
                 "tcp://h:8786"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 4 and all(line.startswith("ltv-mpc: error: ") for line in lines)


@pytest.mark.slow
def test_campaign_resume_of_a_damaged_store(tmp_path, capsys):
    """A corrupt store.json is one line naming it (exit 2, nothing run); a truncated part is
    set aside on --resume and its runs computed again, to the rows they had (seeded by run)."""
    out = tmp_path / "c"
    assert main(["campaign", "--runs", "2", "--seed", "3", "--workers", "1", "--duration", "4",
                 "--out", str(out), "--quiet"]) == 0
    clean = _strip(records_of(out))
    meta = (out / "store.json").read_text()
    (out / "store.json").write_text("{bad")
    capsys.readouterr()
    assert main(["campaign", "--resume", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"ltv-mpc: error: {out / 'store.json'}: got invalid JSON: ") and \
        err.count("\n") == 1, err
    (out / "store.json").write_text(meta)
    part = out / "rows" / "part-000000.parquet"
    part.write_bytes(part.read_bytes()[:100])
    assert main(["campaign", "--resume", str(out), "--json", "-"]) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out)["runs_recomputed"] == 2
    assert ("2 runs recomputed, 0 kept (damaged, set aside: rows/.damaged-part-000000.parquet)"
            in captured.err), captured.err
    assert _strip(records_of(out)) == clean


def records_of(out):
    from sim.campaign.core import records

    return records(load_campaign(out))
