"""Interrupted runs, with real processes and signals: SIGTERM like SIGINT, SIGKILL seen as
"process gone", torn step files, set-up interrupted without claiming saved files, zero steps."""

import json
import os
import signal
import socket
import subprocess
import sys
import time

import pytest

from sim import runner
from sim.results import PROCESS_GONE, load_run, read_steps
from sim.scenario import builtin

SCENARIO = ("name = 'slow'\nduration = 5.0\n"
            "[[agent]]\nkind = 'quadcopter'\nposition = [1.0, 0.0, 2.0]\nweight = 1.0\n"
            "[[agent]]\nkind = 'boat'\nposition = [0.0, 0.0, 0.0]\nweight = 1.0\n")

#: Runs ``ltv-mpc simulate`` with every step slowed down, so that a signal lands mid-run.
SLOW = """
import sys, time
import sim.runner as r
real = r.plant_step
def plant_step(*a, **k):
    time.sleep(0.2)
    return real(*a, **k)
r.plant_step = plant_step
from sim.cli import main
raise SystemExit(main(sys.argv[1:]))
"""


def _start(tmp_path):
    path = tmp_path / "slow.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "run"
    # the kernels run as plain Python: what is tested does not depend on them, and a fresh
    # process would otherwise spend most of its time compiling them
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    proc = subprocess.Popen([sys.executable, "-c", SLOW, "simulate", str(path),
                             "--no-plots", "--out", str(out)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


def _wait_for(condition, proc, timeout=180.0):
    deadline = time.monotonic() + timeout
    while not condition():
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            _, err = proc.communicate()
            pytest.fail(f"condition not reached (rc {proc.returncode}): {err[-2000:]}")
        time.sleep(0.05)


def _steps_written(out, n):
    path = out / "steps.jsonl"
    return lambda: path.exists() and len(path.read_text().splitlines()) >= n


@pytest.mark.slow
def test_sigterm_from_outside_stops_a_run_and_saves_its_steps(tmp_path):
    proc, out = _start(tmp_path)
    _wait_for(_steps_written(out, 2), proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 143
    run = load_run(out)
    assert run.summary["complete"] is False
    assert run.summary["incomplete_reason"] == "interrupted by SIGTERM"
    assert run.status == "incomplete: interrupted by SIGTERM"
    assert run.summary["steps"] == len(run.steps) >= 2
    assert run.log.agent(0).x.shape[0] == len(run.steps) + 1
    assert err.strip().splitlines()[-1] == (
        f"ltv-mpc: interrupted by SIGTERM ({len(run.steps)} completed steps and an incomplete "
        f"summary are saved in {out})")
    assert "Traceback" not in err


@pytest.fixture
def default_handlers():
    """Python's own handlers (a background job inherits SIGINT ignored), restored after."""
    saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    yield
    for s, handler in saved.items():
        signal.signal(s, handler)


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_sigint_and_sigterm_in_the_loop_are_handled_alike(tmp_path, capfd, monkeypatch, sig,
                                                          code, default_handlers):
    from sim.cli import main

    real = runner.plant_step
    calls = []

    def plant_step(*args, **kwargs):
        calls.append(1)
        if len(calls) == 2 * 3:  # during step 2 (two agents per step)
            signal.raise_signal(sig)
        return real(*args, **kwargs)

    monkeypatch.setattr(runner, "plant_step", plant_step)
    path = tmp_path / "slow.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "run"
    assert main(["simulate", str(path), "--no-plots", "--out", str(out), "--quiet"]) == code
    name = signal.Signals(sig).name
    run = load_run(out)
    assert run.summary["incomplete_reason"] == f"interrupted by {name}"
    assert run.summary["steps"] == len(run.steps) == 3
    assert capfd.readouterr().err.strip().splitlines()[-1] == (
        f"ltv-mpc: interrupted by {name} (3 completed steps and an incomplete summary are "
        f"saved in {out})")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL


@pytest.mark.slow
def test_after_sigkill_load_run_reports_the_process_gone(tmp_path):
    proc, out = _start(tmp_path)
    _wait_for(_steps_written(out, 2), proc)
    alive = load_run(out)
    assert alive.status == "running" and alive.summary["pid"] == proc.pid
    assert alive.summary["heartbeat"] >= alive.summary["started"]
    proc.kill()
    proc.communicate(timeout=60)
    with (out / "steps.jsonl").open("a") as f:  # as if killed in the middle of a line
        f.write('{"k": 99, "t": 9.9, "agen')
    run = load_run(out)
    assert run.status == PROCESS_GONE and run.torn
    assert run.summary["incomplete_reason"] == PROCESS_GONE
    assert run.summary["steps"] == len(run.steps) >= 2
    assert [r["k"] for r in run.steps] == list(range(len(run.steps)))
    on_disk = json.loads((out / "summary.json").read_text())
    assert on_disk["incomplete_reason"] == "running"  # the file is left as it was


def test_interrupted_during_set_up_claims_nothing_saved(tmp_path, capfd, monkeypatch,
                                                       default_handlers):
    from sim.cli import main

    def compiling(*args, **kwargs):
        signal.raise_signal(signal.SIGTERM)

    monkeypatch.setattr(runner, "_make_agent", compiling)
    path = tmp_path / "slow.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "run"
    assert main(["simulate", str(path), "--no-plots", "--out", str(out), "--quiet"]) == 143
    err = capfd.readouterr().err
    assert err == "ltv-mpc: interrupted by SIGTERM (during set-up; nothing was saved)\n"
    assert not out.exists()


def test_a_bad_line_before_the_last_is_an_error(tmp_path):
    path = tmp_path / "steps.jsonl"
    path.write_text('{"k": 0}\n{"k": 1\n{"k": 2}\n')
    with pytest.raises(ValueError, match="line 2"):
        read_steps(path)
    path.write_text('{"k": 0}\n{"k": 1}\n')
    assert read_steps(path) == ([{"k": 0}, {"k": 1}], False)


def test_a_dead_pid_on_another_host_is_not_guessed_gone(tmp_path):
    summary = {"complete": False, "incomplete_reason": "running", "pid": 2**22 + 12345,
               "host": "some-other-host", "heartbeat": 0.0}
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert load_run(tmp_path).status == "running"
    summary["host"] = socket.gethostname()
    (tmp_path / "summary.json").write_text(json.dumps(summary))
    assert load_run(tmp_path).status == PROCESS_GONE


def test_a_run_stopped_before_its_first_step_is_not_complete(tmp_path):
    def stop(phase):
        if phase.startswith("running"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        runner.run_scenario(builtin("nominal"), out_dir=tmp_path, on_phase=stop)
    run = load_run(tmp_path)
    assert run.summary["complete"] is False and run.summary["steps"] == 0
    assert run.summary["incomplete_reason"] == "KeyboardInterrupt"
    assert run.summary["rendezvous_time"] is None and "None" not in run.status


def test_a_zero_step_scenario_cannot_be_built():
    """A zero-step run cannot reach the runner: the scenario refuses it, naming duration."""
    from ltv_mpc.errors import ConfigError

    with pytest.raises(ConfigError, match="duration"):
        builtin("nominal").replace(duration=0.04)


def test_an_ignored_signal_stays_ignored(default_handlers):
    from sim.cli.interrupt import signals_as_interrupts

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    with signals_as_interrupts():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL
