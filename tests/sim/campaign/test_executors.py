"""Executors: every item once, failures as results, a bounded window, determinism."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import dask
import distributed  # noqa: F401 -- its config defaults, before dask.config.set
import pytest

from ltv_mpc import ConfigError
from sim.campaign import (
    DaskExecutor,
    ProcessExecutor,
    SerialExecutor,
    make_executor,
)
from sim.campaign.core import CampaignItems
from sim.campaign.runs import TIMING_COLUMNS, run_row


class _Counting(Sequence):
    """A lazy sequence that records how many items were taken before each result."""

    def __init__(self, n: int) -> None:
        self.n, self.taken = n, 0

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i):
        if not 0 <= i < self.n:
            raise IndexError(i)
        self.taken = max(self.taken, i + 1)
        return float(i)


def _window_respected(executor, window: int) -> None:
    items = _Counting(40)
    seen = []
    for i, result in executor.map_unordered(math.sqrt, items):
        assert items.taken <= len(seen) + window + 1
        seen.append(i)
        assert result == math.sqrt(i)
    assert sorted(seen) == list(range(40))


def test_process_executor_keeps_a_bounded_window_and_reports_failures():
    with ProcessExecutor(2, window=3) as ex:
        _window_respected(ex, 3)
        results = dict(ex.map_unordered(math.sqrt, [4.0, -1.0, 9.0]))
    assert results[0] == 2.0 and results[2] == 3.0 and isinstance(results[1], ValueError)
    assert isinstance(dict(SerialExecutor().map_unordered(math.sqrt, [-1.0]))[0], ValueError)


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"executor": "threads"}, "executor"), ({"workers": 0}, "workers"),
    ({"executor": "serial", "scheduler": "tcp://h:8786"}, "scheduler")])
def test_make_executor_errors(kwargs, field):
    with pytest.raises(ConfigError, match=field):
        make_executor(**{"workers": 2, **kwargs})


def test_make_executor_defaults(monkeypatch):
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    assert isinstance(make_executor(1), SerialExecutor)
    assert isinstance(make_executor(2), DaskExecutor)
    assert isinstance(make_executor(2, executor="processes"), ProcessExecutor)
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "tcp://scheduler:8786")
    remote = make_executor(1)
    assert isinstance(remote, DaskExecutor) and remote.scheduler == "tcp://scheduler:8786"
    with pytest.raises(ConfigError, match="scheduler"):
        DaskExecutor(scheduler="scheduler:8786")


@pytest.mark.slow
def test_same_seed_same_rows_on_serial_processes_and_a_two_worker_dask_cluster(small_config):
    items = CampaignItems(small_config, range(4))

    def rows(executor):
        with executor:
            out = {i: r[0] for i, r in executor.map_unordered(run_row, items)}
        return [{k: v for k, v in out[i].items() if k not in TIMING_COLUMNS} for i in range(4)]

    serial = rows(SerialExecutor())
    forked = rows(ProcessExecutor(2, start_method="fork"))
    with dask.config.set({"distributed.worker.multiprocessing-method": "fork"}):
        cluster = DaskExecutor(2, window=2)
        parallel = rows(cluster)
    assert serial == forked == parallel
    assert len({r["quad_position"] for r in serial}) == 4  # four different draws
    assert all((r["reason"] is None) == bool(r["landed"]) for r in serial)


def test_dask_executor_keeps_a_bounded_window_on_a_local_cluster():
    with DaskExecutor(2, window=3, processes=False) as ex:
        _window_respected(ex, 3)
        results = dict(ex.map_unordered(math.sqrt, [4.0, -1.0]))
        assert ex.workers == 2
    assert results[0] == 2.0 and isinstance(results[1], ValueError)


def _die_on_two(x: float) -> float:
    if x == 2.0:
        os._exit(1)  # a worker that dies (a segfault in a native library, an OOM kill)
    return x


def test_a_dead_worker_is_a_result_and_the_pool_starts_afresh():
    with ProcessExecutor(1, window=1) as ex:
        results = dict(ex.map_unordered(_die_on_two, [1.0, 2.0, 3.0, 4.0]))
    assert results[0] == 1.0 and isinstance(results[1], Exception)
    assert results[3] == 4.0  # the runs after the crash still run
