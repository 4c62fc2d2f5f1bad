"""Typed run records: RunLog / AgentTrace against the trajectories.npz of a real run."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ltv_mpc.models.registry import vehicle_class
from sim.records import TIMING_KEYS, RunLog, RunRecordError
from sim.results import load_run
from sim.runner import run_scenario
from sim.scenario import builtin, initial_state

#: The per-agent keys the writer produced before the typed records existed, spelled out here
#: (not taken from sim.records) so that a change of the format fails this test.
OLD_AGENT_KEYS = ("x", "u", "theta", "alpha", "alpha_exceeds", "y_hat_T", "V_o", "triggered",
                  "updated", "stop_met", "fallback", "warm_start_reset", "hard_satisfied",
                  "terminal_miss", "status", "iterations", "prediction_gap", "disturbance",
                  "timing_linearize", "timing_assemble", "timing_solve", "timing_in_solver",
                  "timing_predict", "timing_total", "timing_trigger", "timing_agent",
                  "alpha_bar", "pred0_outputs")
OLD_RUN_KEYS = ("t", "kinds", "negotiating", "msg_step", "msg_sender", "msg_t", "msg_theta",
                "wind_agent", "wind_start", "wind_stop", "wind_acceleration",
                "theta_disagreement")


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """1.5 s of the wind scenario: the wind starts at 0.5 s and the quadcopter renegotiates."""
    out = tmp_path_factory.mktemp("records")
    scenario = builtin("wind").replace(duration=1.5)
    return run_scenario(scenario, out_dir=out)


def test_round_trip_is_equal_and_gives_the_same_keys_dtypes_and_values(short_run):
    log = short_run.log
    again = RunLog.from_arrays(log.to_arrays())
    assert again == log and again is not log
    arrays = log.to_arrays()
    assert list(arrays) == list(short_run.arrays)  # same keys, in the writer's order
    for key, value in short_run.arrays.items():
        assert arrays[key].dtype == value.dtype and arrays[key].shape == value.shape, key
        np.testing.assert_array_equal(arrays[key], value)
    assert set(arrays) == set(OLD_RUN_KEYS) | {f"agent{i}_{k}" for i in range(2)
                                               for k in OLD_AGENT_KEYS}


def test_a_changed_value_makes_the_logs_differ(short_run):
    log = short_run.log
    x = log.agent(0).x.copy()
    x[-1, 0] += 1e-9
    moved = dataclasses.replace(log, agents=(dataclasses.replace(log.agent(0), x=x),
                                             log.agent(1)))
    assert moved != log


def test_typed_fields_are_the_npz_of_the_run(short_run):
    s = short_run.scenario
    on_disk = load_run(short_run.out_dir)
    with np.load(short_run.out_dir / "trajectories.npz", allow_pickle=False) as npz:
        log = RunLog.load(short_run.out_dir)
        assert log == on_disk.log == short_run.log
        assert log.kinds == tuple(str(k) for k in npz["kinds"]) == tuple(a.kind
                                                                          for a in s.agents)
        K = log.steps
        assert K == short_run.summary["steps"] == len(npz["t"]) - 1
        np.testing.assert_allclose(np.diff(log.t), s.dt)
        np.testing.assert_array_equal(log.messages.theta, npz["msg_theta"])
        assert len(log.messages) == short_run.summary["theta_updates"]
        assert len(log.winds) == len(s.winds)
        np.testing.assert_array_equal(log.winds.acceleration, npz["wind_acceleration"])
        for i, (spec, trace) in enumerate(zip(s.agents, log.agents, strict=True)):
            # the first state is the scenario's initial state; shapes follow the model
            model = vehicle_class(spec.kind)()
            np.testing.assert_allclose(trace.x[0], initial_state(model, spec))
            assert trace.x.shape == (K + 1, model.nx) == npz[f"agent{i}_x"].shape
            np.testing.assert_array_equal(trace.u, npz[f"agent{i}_u"])
            assert trace.alpha_bar == float(npz[f"agent{i}_alpha_bar"])
            np.testing.assert_array_equal(trace.alpha_exceeds, trace.alpha > trace.alpha_bar)
            for phase in TIMING_KEYS:
                np.testing.assert_array_equal(trace.timing.phase(phase),
                                              npz[f"agent{i}_timing_{phase}"])
            assert np.all(trace.timing.agent > 0)
            np.testing.assert_array_equal(trace.status, npz[f"agent{i}_status"])
            # each theta update of an agent is one message it sent, at the step of the update
            sent = log.messages.from_agent(i)
            assert len(sent) == short_run.summary["agents"][i]["theta_updates"]
            np.testing.assert_array_equal(sent.step, np.flatnonzero(trace.updated))
        assert len(log.messages) > 0  # the wind made the quadcopter send updates


def test_a_file_in_the_old_format_loads(tmp_path):
    """An npz written key by key as the writer did before the records (two agents, 3 steps)."""
    K, nx, nu = 3, (9, 6), (4, 3)
    flags = {"alpha_exceeds", "triggered", "updated", "stop_met", "fallback",
             "warm_start_reset", "hard_satisfied"}
    rng = np.random.default_rng(0)
    old: dict[str, np.ndarray] = {
        "t": np.arange(K + 1) * 0.1, "kinds": np.array(["quadcopter", "boat"]),
        "negotiating": np.array([True, True, False]),
        "msg_step": np.array([1]), "msg_sender": np.array([1]), "msg_t": np.array([0.1]),
        "msg_theta": np.array([[-0.6, -0.4, 0.0]]), "wind_agent": np.zeros(0, dtype=int),
        "wind_start": np.zeros(0), "wind_stop": np.zeros(0),
        "wind_acceleration": np.zeros((0, 3)), "theta_disagreement": np.array([0.3, 0.1, 0.0])}
    for i in range(2):
        for key in OLD_AGENT_KEYS:
            shape = {"x": (K + 1, nx[i]), "u": (K, nu[i]), "theta": (K, 3), "y_hat_T": (K, 3),
                     "disturbance": (K, nx[i]), "alpha_bar": (), "pred0_outputs": (5, 3)}
            if key in flags:
                value = rng.random(K) < 0.5
            elif key == "status":
                value = np.array(["solved", "solved_inaccurate", "solved"])
            elif key == "iterations":
                value = rng.integers(1, 50, K)
            else:
                value = rng.normal(size=shape.get(key, (K,)))
            old[f"agent{i}_{key}"] = value
    np.savez(tmp_path / "trajectories.npz", **old)
    log = RunLog.load(tmp_path)
    assert log.kinds == ("quadcopter", "boat") and log.steps == K
    boat = log.agent(1)
    np.testing.assert_array_equal(boat.x, old["agent1_x"])
    np.testing.assert_array_equal(boat.timing.in_solver, old["agent1_timing_in_solver"])
    np.testing.assert_array_equal(boat.hard_satisfied, old["agent1_hard_satisfied"])
    assert boat.alpha_bar == float(old["agent1_alpha_bar"])
    np.testing.assert_array_equal(log.messages.from_agent(1).theta, old["msg_theta"])
    assert len(log.messages.from_agent(0)) == 0
    written = log.to_arrays()
    assert set(written) == set(old)
    assert all(np.array_equal(written[k], old[k]) for k in old)


@pytest.mark.parametrize(("change", "key"), [
    ("drop", "agent1_timing_trigger"),
    ("drop", "theta_disagreement"),
    ("drop", "msg_theta"),
    ("drop", "agent0_pred0_outputs"),
    ("add", "agent2_x"),
    ("add", "agent0_velocity"),
])
def test_a_missing_or_extra_key_is_a_one_line_error_naming_it(short_run, change, key):
    arrays = dict(short_run.arrays)
    if change == "drop":
        del arrays[key]
    else:
        arrays[key] = np.zeros(3)
    with pytest.raises(RunRecordError, match=key) as info:
        RunLog.from_arrays(arrays)
    assert "\n" not in str(info.value)
    assert ("missing" if change == "drop" else "unexpected") in str(info.value)


def test_misshapen_arrays_and_bad_names_are_errors(short_run, tmp_path):
    arrays = dict(short_run.arrays)
    arrays["agent0_alpha"] = arrays["agent0_alpha"][:-1]
    with pytest.raises(RunRecordError, match="agent0_alpha: shape"):
        RunLog.from_arrays(arrays)
    arrays = dict(short_run.arrays)
    arrays["negotiating"] = np.append(arrays["negotiating"], True)
    with pytest.raises(RunRecordError, match="negotiating"):
        RunLog.from_arrays(arrays)
    log = short_run.log
    with pytest.raises(RunRecordError, match="timing phase: got 'qp'"):
        log.agent(0).timing.phase("qp")
    with pytest.raises(RunRecordError, match="agent index: got 2"):
        log.agent(2)
    with pytest.raises(FileNotFoundError):
        RunLog.load(tmp_path)
    bad = dict(short_run.arrays)
    del bad["agent0_u"]
    np.savez(tmp_path / "trajectories.npz", **bad)
    with pytest.raises(RunRecordError, match=r"trajectories\.npz: .*'agent0_u' missing"):
        RunLog.load(tmp_path / "trajectories.npz")
