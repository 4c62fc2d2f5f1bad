"""``ltv-mpc terminal`` and ``ltv-mpc bench``: commands whose parsers live in their packages
(:mod:`terminal_sets.report`, :mod:`sim.bench.bench`); imported on use."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import NoReturn

from sim.cli.output import check_json_path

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


def precheck(command: str, rest: list[str]) -> None:
    """Check ``terminal --json FILE`` before its package (and the library) is imported.

    ``bench`` is left to its own parser (its ``--json`` creates missing directories).

    Raises
    ------
    OutputError
        If the file cannot be written.
    """
    if command != "terminal":
        return
    p = _Quiet(add_help=False)
    p.add_argument("--json")
    try:
        known, _ = p.parse_known_args(rest)
    except ValueError:  # e.g. --json without a value: the command's own parser says so
        return
    check_json_path(known.json)


class _Quiet(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise ValueError(message)
