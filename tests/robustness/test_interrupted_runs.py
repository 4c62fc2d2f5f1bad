"""Nothing lost: an interrupted or failing run leaves its steps and an incomplete summary."""

import json

import numpy as np
import pytest

from ltv_mpc import SimulationError
from sim import plant, runner
from sim.cli import main
from sim.results import load_run
from sim.scenario import WindSpec, builtin, dumps

pytestmark = pytest.mark.slow


def _lines(path):
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_keyboard_interrupt_keeps_every_completed_step(tmp_path):
    def stop(info):
        if info.k == 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        runner.run_scenario(builtin("nominal"), out_dir=tmp_path, on_step=stop)
    run = load_run(tmp_path)
    assert [r["k"] for r in run.steps] == [0, 1, 2, 3, 4]
    assert run.summary["complete"] is False
    assert run.summary["incomplete_reason"] == "KeyboardInterrupt"
    assert run.summary["steps"] == 5 and run.log.agent(0).x.shape == (6, 9)
    assert np.all(np.isfinite(run.log.agent(0).x))
    with np.load(tmp_path / "trajectories.npz", allow_pickle=False) as data:
        assert "theta_disagreement" in data.files


def test_error_inside_an_agent_step_saves_the_steps_before(tmp_path, monkeypatch):
    real = runner._agents_step

    def failing(agents, channel, states, k, *args):
        if k == 3:
            raise RuntimeError("boom")
        return real(agents, channel, states, k, *args)

    monkeypatch.setattr(runner, "_agents_step", failing)
    with pytest.raises(RuntimeError, match="boom"):
        runner.run_scenario(builtin("nominal"), out_dir=tmp_path)
    run = load_run(tmp_path)
    assert len(run.steps) == 3 and run.summary["incomplete_reason"] == "RuntimeError: boom"
    assert run.log.agent(1).x.shape == (4, 6) and np.all(np.isfinite(run.log.t))


def _exploding(tmp_path, monkeypatch):
    """A run whose plant diverges when the wind starts, in step 3.

    A finite wind cannot overflow one RK4 period (and scenarios refuse winds above 20 m/s^2),
    so the integrator under wind is made to return NaN.
    """
    real = plant.rk4_substeps

    def diverging(model, x, u, h, substeps, W=None):
        out = real(model, x, u, h, substeps, W)
        return out if W is None or not W.any() else np.full_like(out, np.nan)

    monkeypatch.setattr(plant, "rk4_substeps", diverging)
    wind = WindSpec(agent=0, start=0.3, stop=1.0, acceleration=(0.0, 1.0, 0.0))
    s = builtin("nominal").replace(winds=(wind,))
    path = tmp_path / "explode.toml"
    path.write_text(dumps(s))
    return s, path


def test_non_finite_plant_state_is_a_clear_error_with_data_saved(tmp_path, monkeypatch):
    s, _ = _exploding(tmp_path, monkeypatch)
    with pytest.raises(SimulationError, match="non-finite state"):
        runner.run_scenario(s, out_dir=tmp_path / "run")
    run = load_run(tmp_path / "run")
    assert len(run.steps) == 4  # steps 0..3 recorded; the plant diverged in step 3
    assert "SimulationError" in run.summary["incomplete_reason"]
    x = run.log.agent(0).x
    assert np.all(np.isfinite(x[:-1])) and np.all(np.isnan(x[-1]))


def test_cli_reports_a_failed_run_in_one_line(tmp_path, capsys, monkeypatch):
    _, path = _exploding(tmp_path, monkeypatch)
    out = tmp_path / "cli"
    assert main(["simulate", str(path), "--no-plots", "--quiet", "--out", str(out)]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "non-finite" in err and "Traceback" not in err
    assert json.loads((out / "summary.json").read_text())["complete"] is False
