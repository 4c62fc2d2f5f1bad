"""The garbage collector between the control steps, never inside them (sim.collector)."""

from __future__ import annotations

import gc
import weakref

import pytest

from ltv_mpc import ConfigError
from sim.collector import StepCollector
from sim.runner import run_scenario
from sim.scenario import builtin


class _Cycle:
    def __init__(self) -> None:
        self.me = self


def test_a_run_collects_each_steps_cycles_before_the_next_step_and_never_during_one():
    """Each step leaves a reference cycle behind (the callback's): it is gone by the next
    step, collected between the two, while the automatic collector is off for the whole loop
    and on again after it."""
    seen: list[tuple[bool, bool]] = []
    last: list[weakref.ref] = []

    def on_step(_info) -> None:
        seen.append((gc.isenabled(), bool(last) and last[-1]() is None))
        last.append(weakref.ref(_Cycle()))

    assert gc.isenabled()
    result = run_scenario(builtin("nominal").replace(duration=1.0), on_step=on_step)
    assert gc.isenabled()
    assert len(seen) == 10
    assert all(not enabled for enabled, _ in seen)  # off inside every step
    assert all(collected for _, collected in seen[1:])  # the previous step's cycle is gone
    record = result.summary["gc_between_steps"]
    assert record["steps"] == 10 and 0.0 <= record["max_ms"] <= record["total_ms"]


def test_an_inner_loop_leaves_the_outer_loops_collector_alone():
    was = gc.isenabled()
    try:
        gc.disable()  # a caller that runs without the automatic collector keeps it so
        with StepCollector():
            pass
        assert not gc.isenabled()
        gc.enable()
        with StepCollector() as outer:
            with StepCollector():
                assert not gc.isenabled()
            assert not gc.isenabled()  # the inner exit does not switch it back on
            outer.between_steps()
        assert gc.isenabled() and gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()
        (gc.enable if was else gc.disable)()


def test_a_callers_own_freeze_stays_and_an_unmatched_exit_is_refused():
    gc.freeze()
    try:
        frozen = gc.get_freeze_count()
        assert frozen > 0
        with StepCollector():
            pass
        assert gc.get_freeze_count() == frozen  # not undone by the loop's exit
    finally:
        gc.unfreeze()
    with pytest.raises(RuntimeError, match="without __enter__"):
        StepCollector().__exit__(None, None, None)
    with StepCollector():  # and the next loop still switches the collector off
        assert not gc.isenabled()
    assert gc.isenabled()


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_a_bad_middle_generation_period_is_a_one_line_error(bad):
    with pytest.raises(ConfigError, match=r"middle_every: got .*expected an integer >= 1"):
        StepCollector(middle_every=bad)
