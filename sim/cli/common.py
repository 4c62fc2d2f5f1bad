"""Options every subcommand shares, and the checks run before any work."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def add_json(parser: Any, what: str) -> None:
    """``--json FILE``: also write ``what`` as JSON to FILE, ``-`` for standard output."""
    parser.add_argument("--json", dest="json_path", metavar="FILE",
                        help=f"also write {what} as JSON to FILE ('-': to standard output, "
                        "which then carries nothing else; human lines go to standard error)")


def add_quiet(parser: argparse.ArgumentParser) -> None:
    """``--quiet``: no progress on standard error."""
    parser.add_argument("--quiet", "-q", action="store_true",
                        help="no progress lines or bar on standard error")


def add_out(parser: argparse.ArgumentParser, default: str) -> None:
    """``--out DIR`` and ``--force``."""
    parser.add_argument("--out", type=Path, metavar="DIR",
                        help=f"output directory (default {default}); must be new or empty "
                        "unless --force")
    parser.add_argument("--force", action="store_true",
                        help="use a non-empty --out directory: first delete the files this "
                        "command writes there (other files are left alone)")
