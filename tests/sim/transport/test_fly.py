"""``ltv-mpc fly``: separate processes over zenoh give the in-process results, survive a dead
agent, and leave no process behind.

Each run starts three processes that compile their kernels (tens of seconds on a loaded
machine), so the tests share few runs: ``wind`` and ``nominal`` in lock-step against
``simulate``, one realtime run with a killed platform agent, one interrupted launch.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import psutil
import pytest

from sim.runner import RunResult, run_scenario
from sim.scenario import Scenario, load_scenario
from sim.transport.launcher import FlyResult, Kill, fly, free_port

pytestmark = pytest.mark.slow

DOC = Path(__file__).resolve().parents[3] / "docs" / "transport.md"


def _subscriber_script() -> str:
    """The counting script of docs/transport.md, as printed there."""
    text = DOC.read_text(encoding="utf-8")
    section = text.split("### Counting a run's θ messages from outside", 1)[1]
    match = re.search(r"```python\n(.*?)```", section, re.S)
    assert match is not None
    return match.group(1)


def _remaining(out: Path) -> list[psutil.Process]:
    """Processes whose command line names this run's fly.json."""
    marker = str((out / "fly.json").resolve())
    found = []
    for p in psutil.process_iter(["cmdline"]):
        cmdline = p.info.get("cmdline") or []
        if any(marker in part for part in cmdline):
            found.append(p)
    return found


def _sent(out: Path, n_agents: int) -> list[tuple[int, int, tuple[float, ...]]]:
    """(step, sender, theta) of every theta message sent, in send order per step."""
    rows = []
    for i in range(n_agents):
        for line in (out / f"agent{i}.jsonl").read_text(encoding="utf-8").splitlines():
            r = json.loads(line)
            rows += [(m["step"], i, tuple(m["theta"])) for m in r["messages"]]
    return sorted(rows, key=lambda m: (m[0], m[1]))


def _assert_same_as_simulate(s: Scenario, fr: FlyResult) -> RunResult:
    result = run_scenario(s)
    ref = result.summary
    got = fr.summary
    assert got["complete"], got.get("incomplete_reason")
    for key in ("theta_updates", "messages_sent", "landed", "touchdown_time",
                "rendezvous_time", "steps", "negotiation_steps", "landing_offset_xy",
                "theta_final"):
        assert got[key] == ref[key], key
    assert [a["theta_updates"] for a in got["agents"]] == [a["theta_updates"]
                                                            for a in ref["agents"]]
    for a, b in zip(got["agents"], ref["agents"], strict=True):
        assert a["final_output"] == pytest.approx(b["final_output"], abs=1e-12)
    assert got["messages_lost"] == 0 and got["deaths"] == []
    assert all(a["held_inputs"] == 0 for a in got["agents"])
    assert all(code == 0 for code in got["exit_codes"].values()), got["exit_codes"]
    assert _remaining(fr.out_dir) == []
    return result


def test_wind_lock_step_equals_simulate_and_outside_subscriber_counts_it(
        tmp_path: Path) -> None:
    s = load_scenario("wind")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    script = tmp_path / "count_theta.py"
    script.write_text(_subscriber_script(), encoding="utf-8")
    counter = subprocess.Popen([sys.executable, str(script), endpoint], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(1.0)  # the counter listens before the run connects to it
        fr = fly(s, out_dir=tmp_path / "run", connect=[endpoint], ready_timeout=300.0)
        out, err = counter.communicate(timeout=30)
    finally:
        if counter.poll() is None:
            counter.kill()
            counter.wait()
    assert counter.returncode == 0, err
    ref = _assert_same_as_simulate(s, fr)
    # the same messages, sender by sender and step by step, with the same theta
    assert _sent(fr.out_dir, len(s.agents)) == [(m.step, m.sender, m.theta)
                                                 for m in ref.messages]
    assert fr.summary["messages_on_wire"] == fr.summary["messages_sent"] > 0
    assert int(out.strip()) == fr.summary["messages_on_wire"]


def test_nominal_lock_step_equals_simulate(tmp_path: Path) -> None:
    s = load_scenario("nominal")
    fr = fly(s, out_dir=tmp_path / "run", ready_timeout=300.0)
    _assert_same_as_simulate(s, fr)
    assert fr.summary["landed"]
    assert (tmp_path / "run" / "logs" / "plant.log").exists()


def test_killed_platform_agent_lander_holds_safe_height_realtime(tmp_path: Path) -> None:
    s = load_scenario("nominal").replace(duration=3.0)
    fr = fly(s, out_dir=tmp_path / "run", realtime=True, kills=[Kill(agent=1, t=1.0)],
             ready_timeout=300.0)
    summ = fr.summary
    assert summ["complete"], summ.get("incomplete_reason")
    assert [d["agent"] for d in summ["deaths"]] == [1]
    assert summ["deaths"][0]["how"] == "killed by signal 9 (--kill)"
    assert summ["deaths"][0]["t"] >= 1.0
    quad, boat = summ["agents"]
    assert boat["outcome"] == "dead"
    assert quad["outcome"] == "airborne" and "platform agent1 lost" in quad["reason"]
    assert not summ["landed"] and not summ["touchdown"] and not summ["rendezvous"]
    assert summ["exit_codes"]["agent1"] == -signal.SIGKILL
    assert summ["exit_codes"]["plant"] == 0 and summ["exit_codes"]["agent0"] == 0
    # after the loss the quadcopter's reference is 1 m above the deck and it stays above it
    rows = [json.loads(line) for line in
            (fr.out_dir / "agent0.jsonl").read_text(encoding="utf-8").splitlines()]
    held = [r for r in rows if r["hold"]]
    assert held and all(r["theta"][2] == pytest.approx(s.platform_height + 1.0) for r in held)
    plant = [json.loads(line) for line in
             (fr.out_dir / "plant.jsonl").read_text(encoding="utf-8").splitlines()]
    first_hold = held[0]["k"]
    assert min(r["x"][0][2] for r in plant[first_hold:]) > s.platform_height + 0.3
    # realtime figures are reported for every agent
    assert quad["step_ms"]["max"] >= quad["step_ms"]["median"] > 0.0
    assert isinstance(quad["deadline_misses"], int) and isinstance(quad["held_inputs"], int)
    assert _remaining(fr.out_dir) == []


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL], ids=["ctrl-c", "kill-9"])
def test_stopping_the_launcher_during_warm_up_leaves_no_process(tmp_path: Path,
                                                                 sig: signal.Signals) -> None:
    out = tmp_path / "run"
    env = {**os.environ, "LTV_MPC_FAST": "1"}
    launcher = subprocess.Popen(
        [sys.executable, "-c", "from sim.cli import main; raise SystemExit(main())", "fly",
         "nominal", "--out", str(out)], env=env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    try:
        parent = psutil.Process(launcher.pid)
        deadline = time.monotonic() + 60.0
        while len(parent.children()) < 3 and time.monotonic() < deadline:
            time.sleep(0.2)
        children: list[Any] = parent.children()
        assert len(children) == 3
        launcher.send_signal(sig)
        _, err = launcher.communicate(timeout=60)
    finally:
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait()
    _gone, alive = psutil.wait_procs(children, timeout=10)
    assert alive == [] and _remaining(out) == []
    if sig == signal.SIGKILL:  # the lifeline: the processes die with their launcher
        assert launcher.returncode == -signal.SIGKILL
        return
    assert launcher.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    summary = json.loads((out / "summary.json").read_text(encoding="utf-8"))
    assert summary["complete"] is False and "SIGINT" in summary["incomplete_reason"]
