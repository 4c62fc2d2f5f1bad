"""``ltv-mpc terminal`` and ``ltv-mpc bench``: commands whose parsers live in their packages
(:mod:`terminal_sets.report`, :mod:`sim.bench.bench`); imported on use."""

from __future__ import annotations

from collections.abc import Callable

#: The delegated commands and the one-line help shown by ``ltv-mpc --help``.
COMMANDS = {"terminal": "terminal-set report of the paper's agents (ltv-mpc terminal --help)",
            "bench": "timing benchmark of the solvers (ltv-mpc bench --help)"}


def load(command: str) -> Callable[[list[str]], int]:
    """The entry point of ``command``.

    Raises
    ------
    ImportError
        If its package (or a dependency of it) is not installed.
    """
    if command == "terminal":
        from terminal_sets.report import terminal_command

        return terminal_command
    from sim.bench.bench import bench_command

    return bench_command
