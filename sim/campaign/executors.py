"""Executors: run a function on many items and yield the results as they complete.

Every executor has one method, ``map_unordered(fn, items)``, which yields ``(index, result)``
pairs in completion order; a result that could not be obtained (an exception in ``fn``, a dead
worker) is yielded as the exception, never raised. At most ``window`` items are in flight at
any time (submitted and not yet yielded), so a campaign of millions of runs never creates
millions of futures; the next item is submitted as each result is yielded. An executor that
holds workers (a process pool, a Dask client) keeps them between calls until :meth:`close`
(or the end of a ``with`` block), so the workers' one-time start (imports, numba compilation)
is paid once per campaign, not once per call.

* :class:`SerialExecutor`: in this process, one item after the other (debugging, tests).
* :class:`ProcessExecutor`: a :class:`concurrent.futures.ProcessPoolExecutor`.
* :class:`DaskExecutor`: :mod:`dask.distributed`, by default on a ``LocalCluster`` with one
  single-threaded worker process per core (``threads_per_worker=1``: OSQP and the numba
  kernels mix native and GIL-bound code), or on a running cluster given by its scheduler
  address (``tcp://host:8786``, or the ``DASK_SCHEDULER_ADDRESS`` environment variable).

Items travel to worker processes by pickling (between our own processes only).
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import uuid
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from types import TracebackType
from typing import Any, Protocol

from ltv_mpc.errors import bad_value

logger = logging.getLogger(__name__)

#: Executor names accepted by :func:`make_executor` (and ``--executor``).
EXECUTORS = ("serial", "processes", "dask")

#: Environment variable naming a running Dask scheduler.
SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"


class Executor(Protocol):
    """Runs ``fn`` on every item and yields ``(index, result)`` as results complete.

    A result that could not be obtained (an exception, a crashed worker) is yielded as the
    exception.
    """

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]: ...


def _check_count(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise bad_value(name, value, "an integer >= 1")
    return value


class _Closing:
    """``with`` support: :meth:`close` on exit."""

    def close(self) -> None:
        """Release the workers (nothing to do by default)."""

    def __enter__(self) -> Any:
        return self

    def __exit__(self, kind: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


class SerialExecutor(_Closing):
    """Runs the items one after the other in this process."""

    name = "serial"
    workers = 1

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(i, fn(items[i]))`` in order."""
        for i, item in enumerate(items):
            try:
                yield i, fn(item)
            except Exception as exc:  # noqa: BLE001 -- the contract: report, don't raise
                yield i, exc


class ProcessExecutor(_Closing):
    """Runs the items on a process pool kept until :meth:`close`.

    Parameters
    ----------
    max_workers
        Worker processes (default 2, the cores of the reference machine).
    window
        Items in flight at most (default ``4 * max_workers``).
    start_method
        :mod:`multiprocessing` start method (default the platform's).
    """

    def __init__(self, max_workers: int = 2, *, window: int | None = None,
                 start_method: str | None = None) -> None:
        self.max_workers = _check_count("workers", max_workers)
        self.window = _check_count("window", window) if window is not None else 4 * max_workers
        if start_method is not None and start_method not in multiprocessing.get_all_start_methods():
            raise bad_value("start_method", start_method,
                            f"one of {', '.join(multiprocessing.get_all_start_methods())}")
        self.start_method = start_method
        self.workers = max_workers
        self.name = f"processes({max_workers})"
        self._pool: ProcessPoolExecutor | None = None

    def _get_pool(self) -> ProcessPoolExecutor:
        if self._pool is None:
            context = (multiprocessing.get_context(self.start_method)
                       if self.start_method is not None else None)
            self._pool = ProcessPoolExecutor(max_workers=self.max_workers, mp_context=context)
        return self._pool

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(i, fn(items[i]))`` as the workers finish; pending work is cancelled on exit."""
        futures: dict[Future[Any], int] = {}
        queue = iter(enumerate(items))

        def submit_next() -> None:
            for i, item in queue:
                try:
                    future = self._get_pool().submit(fn, item)
                except BrokenProcessPool:  # a worker died: the pool is unusable, start afresh
                    self.close(wait=False)
                    future = self._get_pool().submit(fn, item)
                futures[future] = i
                return

        for _ in range(self.window):
            submit_next()
        try:
            while futures:
                done, _ = wait(list(futures), return_when=FIRST_COMPLETED)
                for future in done:
                    i = futures.pop(future)
                    submit_next()
                    try:
                        result = future.result()
                    except Exception as exc:  # noqa: BLE001 -- a dead worker is its result
                        result = exc
                    yield i, result
        finally:
            for future in futures:
                future.cancel()
            if futures and any(not f.done() for f in futures):
                # an interrupted map: the pool may still be busy; start afresh next time
                self.close(wait=False)

    def close(self, wait: bool = True) -> None:
        """Shut the pool down (its pending work is cancelled)."""
        if self._pool is not None:
            self._pool.shutdown(wait=wait, cancel_futures=True)
            self._pool = None


class DaskExecutor(_Closing):
    """Runs the items on :mod:`dask.distributed`.

    Parameters
    ----------
    workers
        Worker processes of the ``LocalCluster`` (default one per core); ignored with a
        scheduler address.
    scheduler
        Address of a running scheduler (``tcp://host:8786``); ``None`` uses
        ``DASK_SCHEDULER_ADDRESS`` if it is set, else starts a ``LocalCluster``.
    window
        Items in flight at most (default four per worker thread of the cluster).
    processes
        ``LocalCluster`` workers as processes (default) or as threads of this process.
    """

    def __init__(self, workers: int | None = None, *, scheduler: str | None = None,
                 window: int | None = None, processes: bool = True) -> None:
        self.n_workers = _check_count("workers", workers) if workers is not None else None
        address = scheduler if scheduler is not None else os.environ.get(SCHEDULER_ENV) or None
        if address is not None and (not isinstance(address, str) or "://" not in address):
            raise bad_value("scheduler", address, "an address like tcp://host:8786")
        self.scheduler = address
        self.window = _check_count("window", window) if window is not None else None
        self.processes = processes
        self._client: Any = None
        self._cluster: Any = None
        where = address if address is not None else f"local({workers or os.cpu_count()})"
        self.name = f"dask({where})"

    @property
    def workers(self) -> int:
        """Worker threads of the cluster (its size before it is started)."""
        if self._client is None:
            return self.n_workers or os.cpu_count() or 1
        return max(1, sum(self._client.nthreads().values()))

    def _get_client(self) -> Any:
        if self._client is None:
            from dask.distributed import Client, LocalCluster

            if self.scheduler is not None:
                self._client = Client(self.scheduler, set_as_default=False)
            else:
                self._cluster = LocalCluster(n_workers=self.n_workers or os.cpu_count() or 1,
                                             threads_per_worker=1, processes=self.processes,
                                             dashboard_address=":0",
                                             silence_logs=logging.ERROR)
                self._client = Client(self._cluster, set_as_default=False)
            logger.info("dask: %s, %d worker threads", self._client, self.workers)
        return self._client

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(i, fn(items[i]))`` as the workers finish; pending work is cancelled on exit."""
        from dask.distributed import as_completed

        client = self._get_client()
        window = self.window or 4 * self.workers
        tag = uuid.uuid4().hex[:8]
        index: dict[str, int] = {}
        pending = as_completed(loop=client.loop)
        queue = iter(enumerate(items))

        def submit_next() -> None:
            for i, item in queue:
                future = client.submit(fn, item, key=f"run-{tag}-{i}", pure=False)
                index[future.key] = i
                pending.add(future)
                return

        for _ in range(window):
            submit_next()
        try:
            for future in pending:
                i = index.pop(future.key)
                submit_next()
                try:
                    result = future.result()
                except Exception as exc:  # noqa: BLE001 -- a killed worker is its result
                    result = exc
                future.release()
                yield i, result
        finally:
            if index:
                client.cancel(list(pending.futures))

    def close(self) -> None:
        """Close the client and the cluster this executor started."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None


def make_executor(workers: int = 2, *, executor: str | None = None,
                  scheduler: str | None = None) -> Any:
    """The executor for the command line's ``--workers``, ``--executor`` and ``--scheduler``.

    Parameters
    ----------
    workers
        Worker processes (ignored by a running Dask cluster).
    executor
        ``"serial"``, ``"processes"`` or ``"dask"``; ``None`` chooses ``"dask"`` when a
        scheduler address is given (or ``DASK_SCHEDULER_ADDRESS`` is set), ``"serial"`` for one
        worker and ``"dask"`` (a ``LocalCluster``) otherwise.
    scheduler
        Address of a running Dask scheduler.

    Raises
    ------
    ConfigError
        On an unknown executor name, a bad count or a scheduler with another executor.
    """
    _check_count("workers", workers)
    remote = scheduler is not None or bool(os.environ.get(SCHEDULER_ENV))
    if executor is None:
        executor = "dask" if remote or workers > 1 else "serial"
    if executor not in EXECUTORS:
        raise bad_value("executor", executor, f"one of {', '.join(EXECUTORS)}")
    if scheduler is not None and executor != "dask":
        raise bad_value("scheduler", scheduler, "no scheduler unless the executor is dask")
    if executor == "serial":
        return SerialExecutor()
    if executor == "processes":
        return ProcessExecutor(workers)
    return DaskExecutor(workers, scheduler=scheduler)
