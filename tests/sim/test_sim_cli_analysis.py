"""The ltv-mpc command line and the analysis helpers."""

import json
from dataclasses import replace

import numpy as np
import pytest

from sim.analysis import (
    format_table,
    summary_table,
    sweep,
    theta_update_counts,
    with_wind_strength,
)
from sim.cli import main
from sim.plots import FILES
from sim.records import MessageLog
from sim.scenario import builtin, loads


def test_scenarios_lists_builtins(capsys):
    assert main(["scenarios"]) == 0
    names = capsys.readouterr().out.split()
    assert {"nominal", "wind", "wind-no-terminal"} <= set(names)


def test_show_loads_back(capsys):
    assert main(["scenarios", "--show", "wind"]) == 0
    assert loads(capsys.readouterr().out) == builtin("wind")


@pytest.mark.slow
def test_simulate_writes_outputs_and_json(tmp_path, capsys):
    case = tmp_path / "short.toml"
    case.write_text(
        "name = 'short'\nduration = 1.0\n"
        "[[agent]]\nkind = 'quadcopter'\nposition = [1.0, 0.0, 2.0]\nweight = 1.0\n"
        "[[agent]]\nkind = 'boat'\nposition = [0.0, 0.0, 0.0]\nweight = 1.0\n")
    out = tmp_path / "run"
    assert main(["simulate", str(case), "--out", str(out), "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["scenario"] == "short" and summary["steps"] == 10
    for name in ("summary.json", "steps.jsonl", "trajectories.npz", "scenario.toml", *FILES):
        assert (out / name).is_file(), name


@pytest.mark.parametrize(("argv", "needle"), [
    (["simulate", "missing-file.toml"], "missing-file.toml"),
    (["simulate", "no-such-builtin"], "no-such-builtin"),
    (["scenarios", "--show", "nope"], "nope"),
])
def test_user_errors_are_one_line_exit_2(argv, needle, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("ltv-mpc: error: ") and needle in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_bad_file_error_names_the_key(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[agent]]\nkind = 'quadcopter'\nposition = [0.0, 0.0, 1.0]\n"
                   "weight = 1.0\ncolour = 'red'\n")
    assert main(["simulate", str(bad), "--no-plots", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "agent[0].colour" in err and err.count("\n") == 1


def test_analysis_tables_and_counts(blank_run_log):
    rows = summary_table([{"scenario": "a", "theta_updates": 2, "extra": 1}],
                         columns=("scenario", "theta_updates"))
    assert rows == [{"scenario": "a", "theta_updates": 2}]
    assert "| a | 2 |" in format_table(rows)
    messages = MessageLog(step=np.array([0, 1, 1]), sender=np.array([0, 0, 1]),
                          t=np.array([0.0, 0.1, 0.1]), theta=np.zeros((3, 3)))
    log = replace(blank_run_log(("quadcopter", "boat"), 3), messages=messages)
    assert theta_update_counts(log) == {0: 2, 1: 1}


def test_wind_strength_and_sweep_with_a_stub_runner():
    base = builtin("nominal")
    windy = with_wind_strength(base, 6.0)
    assert windy.winds[0].acceleration == (0.0, 6.0, 0.0) and windy.winds[0].start == 0.5

    class Stub:
        def __init__(self, scenario):
            self.summary = {"eta": scenario.eta, "wind": [w.acceleration for w in
                                                           scenario.winds]}

    rows = sweep(base, "eta", [0.05, 0.2], run=Stub)
    assert [r["eta"] for r in rows] == [0.05, 0.2] and rows[0]["parameter"] == "eta"
    rows = sweep(builtin("wind"), "wind", [3.0], run=Stub)
    assert rows[0]["wind"] == [(0.0, 3.0, 0.0)]
