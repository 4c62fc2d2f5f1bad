"""The ``ltv-mpc terminal`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ltv_mpc.models import Quadcopter
from terminal_sets import steady_state_linearization
from terminal_sets.report import paper_weights, terminal_command

KEYS = {"kind", "K", "P", "kappa", "kappa_bound", "r1", "alpha_bar", "binding_constraint",
        "margins", "paper_alpha_bar"}


def test_json_output(tmp_path, capsys):
    path = tmp_path / "terminal.json"
    assert terminal_command(["--agent", "quadcopter", "--json", str(path)]) == 0
    out = capsys.readouterr().out
    assert "alpha_bar" in out and "0.2064" in out and "Lemma 2" in out
    (entry,) = json.loads(path.read_text())["agents"]
    assert set(entry) >= KEYS
    assert entry["kind"] == "quadcopter"
    assert entry["paper_alpha_bar"] == 0.2064
    K, P, kappa = np.array(entry["K"]), np.array(entry["P"]), entry["kappa"]
    Q, R = paper_weights("quadcopter")
    A, B = steady_state_linearization(Quadcopter())
    A_shift = A + B @ K + kappa * np.eye(9)
    residual = A_shift.T @ P + P @ A_shift + Q + K.T @ R @ K
    assert np.max(np.abs(residual)) <= 1e-9
    assert entry["margins"]["decrease_max"] <= 0


@pytest.mark.parametrize("argv", [
    ["--agent", "boat", "--kappa", "5"],
    ["--agent", "quadcopter", "--kappa", "-0.5"],
    ["--kappa", "0.95"],  # inside the quadcopter's bound (1), outside the boat's (0.867)
    ["--kappa-fraction", "1.2"],
    ["--kappa", "nan"],
])
def test_bad_kappa_is_one_line_and_exit_2(argv, capsys):
    """Each error names the flag as typed (not the library's field) and the range; only the
    model's own bound (the boat's) is known after the parse."""
    assert terminal_command([*argv, "--quiet"]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("ltv-mpc: error: ")
    assert f"{argv[-2]}: got" in lines[0] and "[0, " in lines[0]
    assert "Traceback" not in captured.err
    assert captured.out == ""


def test_progress_lines_on_stderr_and_quiet_silences_them(capsys):
    assert terminal_command(["--agent", "boat", "--points", "20"]) == 0
    err = capsys.readouterr().err
    assert err.startswith("ltv-mpc terminal: boat (1/1): terminal ingredients")
    assert terminal_command(["--agent", "boat", "--points", "20", "--quiet"]) == 0
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("points", ["0", "1", "x", "2.5"])
def test_bad_points_are_refused_before_any_work(points, capsys):
    """``--points`` below 2 (the check's half on the boundary, half inside) is a parse error:
    no progress line first, the flag named."""
    assert terminal_command(["--points", points]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--points: got" in err and "integer >= 2" in err


def test_usage_error_is_one_line(capsys):
    assert terminal_command(["--agent", "submarine"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
