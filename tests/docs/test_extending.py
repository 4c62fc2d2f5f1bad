"""docs/extending.md runs as written: its files into an empty folder, its command there."""

from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "extending.md"
FENCE = re.compile(r"^```(\w+)([^\n]*)\n(.*?)^```", re.M | re.S)


def _blocks() -> list[tuple[str, str, str]]:
    """``(language, file name or "", body)`` of every code block of the doc."""
    out = []
    for lang, info, body in FENCE.findall(DOC.read_text(encoding="utf-8")):
        name = re.search(r"file=(\S+)", info)
        out.append((lang, name.group(1) if name else "", body))
    return out


def test_the_doc_has_the_vehicle_the_scenario_and_one_command() -> None:
    files = {name for _, name, _ in _blocks() if name}
    assert files == {"my_vehicles.py", "rover.toml"}
    commands = [body for lang, _, body in _blocks() if lang == "sh"]
    assert len(commands) == 1 and commands[0].startswith("ltv-mpc simulate rover.toml")


@pytest.mark.slow
def test_the_rover_example_lands(tmp_path: Path) -> None:
    for _, name, body in _blocks():
        if name:
            (tmp_path / name).write_text(body, encoding="utf-8")
    (command,) = [body for lang, _, body in _blocks() if lang == "sh"]
    argv = shlex.split(command)
    assert argv[0] == "ltv-mpc"
    # The doc's own command, plus a machine-readable summary for the assertions.
    done = subprocess.run([sys.executable, "-m", "sim.cli", *argv[1:], "--quiet", "--json",
                           "-", "--out", str(tmp_path / "run")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["rendezvous"] and summary["touchdown"]
    assert summary["landed"], summary["landing_offset_xy"]
    rover = summary["agents"][1]
    assert rover["kind"] == "rover"  # the class's kind, not the text that named it
    # The rover moved to the rendezvous point: its final output is within a deck's half-width
    # of the quadcopter's touchdown point.
    quad = summary["agents"][0]
    gap = sum((a - b) ** 2 for a, b in zip(rover["final_output"][:2],
                                           quad["final_output"][:2], strict=True)) ** 0.5
    assert gap < 0.5
    assert summary["max_constraint_violation"] <= 1e-6


@pytest.mark.parametrize(("a_max", "got", "lower"), [("-1.5", "-1.5", "1.5"),
                                                     ("0.0", "0.0", "0.0")])
def test_a_rover_parameter_that_empties_its_input_box_is_one_line(tmp_path: Path, a_max: str,
                                                                  got: str, lower: str) -> None:
    """``a_max <= 0`` makes the rover's input interval ``[-a_max, a_max]`` empty or a point:
    the command refuses the scenario with one line naming the bound, exit 2, before any work."""
    for _, name, body in _blocks():
        if name == "rover.toml":
            body = body.replace("a_max = 1.5", f"a_max = {a_max}")
            assert f"a_max = {a_max}" in body
        if name:
            (tmp_path / name).write_text(body, encoding="utf-8")
    done = subprocess.run([sys.executable, "-m", "sim.cli", "simulate", "rover.toml",
                           "--no-plots", "--out", str(tmp_path / "run")], cwd=tmp_path,
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 2, done.stderr
    assert done.stderr.count("\n") == 1 and "Traceback" not in done.stderr, done.stderr
    assert (f"agent[1].params (a_max = {a_max}): Rover.u_upper[0] (ax): got {got}, "
            f"expected > u_lower[0] = {lower}") in done.stderr
    assert not (tmp_path / "run").exists()
