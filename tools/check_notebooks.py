"""Fail when a committed notebook carries outputs or execution counts (they must be clean)."""

from __future__ import annotations

import json
import sys
from pathlib import Path


def dirty_cells(path: Path) -> list[int]:
    """Indices of code cells of ``path`` that have outputs or an execution count."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    return [i for i, cell in enumerate(nb.get("cells", []))
            if cell.get("cell_type") == "code"
            and (cell.get("outputs") or cell.get("execution_count") is not None)]


def main(argv: list[str]) -> int:
    """Check every notebook under the given folders; print one line per dirty notebook."""
    bad = 0
    for folder in argv or ["notebooks"]:
        for path in sorted(Path(folder).glob("*.ipynb")):
            cells = dirty_cells(path)
            if cells:
                print(f"{path}: outputs committed in cells {cells}; clear them "
                      "(jupyter nbconvert --clear-output --inplace)", file=sys.stderr)
                bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
