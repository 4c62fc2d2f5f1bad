"""Where the code names a vehicle kind by a string literal: `python tools/kind_literals.py [DIR]`.

A vehicle is a plug-in: outside the vehicle definitions (``ltv_mpc/models/``) no module may name
a built-in kind by a literal (``"quadcopter"``, ``"boat"``) — not to compare, not as a key, not to
build one. Docstrings and comments do not count (a literal counts only when the whole string is
the kind). Prints ``path:line: literal`` for each, and the count; ``tests/test_layout.py`` runs it.
"""

from __future__ import annotations

import ast
import io
import sys
import tokenize
from pathlib import Path

KINDS = frozenset({"quadcopter", "boat"})
PACKAGES = ("ltv_mpc", "terminal_sets", "sim", "benchmarks")
ALLOWED = ("ltv_mpc/models/",)


def kind_literals(root: Path) -> list[tuple[str, int, str]]:
    """``(path relative to root, line, literal)`` of every kind literal in the packages."""
    found: list[tuple[str, int, str]] = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            if rel.startswith(ALLOWED):
                continue
            source = path.read_text(encoding="utf-8")
            for tok in tokenize.generate_tokens(io.StringIO(source).readline):
                if tok.type != tokenize.STRING:
                    continue
                try:
                    value = ast.literal_eval(tok.string)
                except (ValueError, SyntaxError):
                    continue
                if value in KINDS:
                    found.append((rel, tok.start[0], tok.string))
    return found


def main(argv: list[str]) -> int:
    """Print the literals and their count; exit 1 when there is any."""
    root = Path(argv[0]) if argv else Path(__file__).resolve().parent.parent
    found = kind_literals(root)
    for rel, line, literal in found:
        print(f"{rel}:{line}: {literal}")
    print(f"{len(found)} kind literals outside the vehicle definitions")
    return 1 if found else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
