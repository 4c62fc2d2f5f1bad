"""BLAS and OpenMP pinned to one thread for the benchmark, and the record of what was pinned.

numpy's BLAS (OpenBLAS or MKL) and the OpenMP runtimes of the solvers start one thread per core.
On a small machine whose other cores are busy, those threads make a dense baseline (qpmpc's
condensed QP) many times slower while the sparse ADMM loop is unaffected, so an unpinned run
inflates the speed-up. :func:`pinned_threads` sets both the environment variables (read by the
libraries loaded later and by child processes) and, through ``threadpoolctl``, the libraries
already loaded, and yields the record for the JSON's machine block.
"""

from __future__ import annotations

import contextlib
import importlib
import os
from collections.abc import Iterator
from typing import Any

#: Environment variables read by OpenBLAS, OpenMP runtimes, MKL and Apple's Accelerate.
THREAD_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
#: Numerical packages imported before pinning, so that the libraries they load are pinned too.
PRELOAD = ("numpy", "scipy.linalg", "osqp", "clarabel", "casadi", "daqp", "qpmpc", "piqp")


def pinned_env(threads: int = 1, base: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of ``base`` (default ``os.environ``) with every :data:`THREAD_ENV` set."""
    env = dict(os.environ if base is None else base)
    env.update({name: str(threads) for name in THREAD_ENV})
    return env


def pool_rows(before: list[dict[str, Any]], after: list[dict[str, Any]],
              ) -> list[dict[str, Any]]:
    """One row per thread pool: library, API, threads before pinning and under it.

    Parameters
    ----------
    before, after
        ``threadpoolctl.threadpool_info()`` outside and inside the limit; pools are matched by
        their ``filepath`` (a pool first loaded under the limit has ``num_threads_before`` None).
    """
    first = {p.get("filepath"): p for p in before}
    rows = []
    for pool in after:
        prior = first.get(pool.get("filepath"))
        rows.append({"prefix": pool.get("prefix"), "user_api": pool.get("user_api"),
                     "internal_api": pool.get("internal_api"),
                     "version": pool.get("version"), "filepath": pool.get("filepath"),
                     "num_threads_before": None if prior is None else prior.get("num_threads"),
                     "num_threads_after": pool.get("num_threads")})
    return rows


@contextlib.contextmanager
def pinned_threads(threads: int = 1) -> Iterator[dict[str, Any]]:
    """Pin BLAS and OpenMP to ``threads`` threads; yields the record of the pinning.

    The environment variables of :data:`THREAD_ENV` are set for the duration (and restored),
    the packages of :data:`PRELOAD` that are installed are imported first, then
    ``threadpoolctl.threadpool_limits`` pins every loaded pool.

    Yields
    ------
    dict
        ``{"threads": threads, "env": {...}, "libraries": [rows of pool_rows]}``, filled on
        entry; :func:`refresh` adds the pools loaded later.
    """
    from threadpoolctl import threadpool_info, threadpool_limits

    saved = {name: os.environ.get(name) for name in THREAD_ENV}
    before = threadpool_info()
    os.environ.update({name: str(threads) for name in THREAD_ENV})
    try:
        for name in PRELOAD:
            with contextlib.suppress(ImportError):
                importlib.import_module(name)
        with threadpool_limits(limits=threads):
            record: dict[str, Any] = {
                "threads": threads, "env": {name: str(threads) for name in THREAD_ENV},
                "libraries": pool_rows(before, threadpool_info()), "_before": before}
            yield record
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def refresh(record: dict[str, Any]) -> dict[str, Any]:
    """The record with the pools as they are now (libraries loaded during the run included).

    Call it inside :func:`pinned_threads`; the private ``_before`` entry is dropped.
    """
    from threadpoolctl import threadpool_info

    out = {k: v for k, v in record.items() if not k.startswith("_")}
    out["libraries"] = pool_rows(record.get("_before", []), threadpool_info())
    return out
