"""Check the committed notebooks: clean (no outputs) and telling their story.

A notebook fails when

* a code cell carries outputs or an execution count (commit them cleared);
* its first cell is not a markdown cell stating the question it answers (a sentence ending in
  ``?``);
* a cell that draws a figure is not followed by a cell saying what to read in it: a markdown
  cell, or a code cell that renders Markdown from the run (``display(Markdown(...))``) and
  draws nothing itself.

:func:`figure_cells` finds figure cells in the source (a call of ``Image(``,
``figure_png(``, ``run_figures(``, ``plt.show(`` or ``.savefig(``); :func:`executed_problems`
applies the same rule to an executed notebook by its outputs (a code cell with an
``image/png`` output), which the notebook tests use.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

#: Calls that put a figure in the notebook.
FIGURE_CALL = re.compile(r"\b(Image|figure_png|run_figures)\(|plt\.show\(|\.savefig\(")
#: Call that renders Markdown from computed values.
MARKDOWN_CALL = re.compile(r"\bMarkdown\(")


def _source(cell: dict[str, Any]) -> str:
    src = cell.get("source", "")
    return "".join(src) if isinstance(src, list) else str(src)


def dirty_cells(path: Path) -> list[int]:
    """Indices of code cells of ``path`` that have outputs or an execution count."""
    nb = json.loads(path.read_text(encoding="utf-8"))
    return [i for i, cell in enumerate(nb.get("cells", []))
            if cell.get("cell_type") == "code"
            and (cell.get("outputs") or cell.get("execution_count") is not None)]


def _draws(cell: dict[str, Any]) -> bool:
    return cell.get("cell_type") == "code" and bool(FIGURE_CALL.search(_source(cell)))


def _explains(cell: dict[str, Any] | None) -> bool:
    if cell is None:
        return False
    if cell.get("cell_type") == "markdown":
        return bool(_source(cell).strip())
    return (cell.get("cell_type") == "code" and bool(MARKDOWN_CALL.search(_source(cell)))
            and not _draws(cell))


def figure_cells(cells: list[dict[str, Any]]) -> list[int]:
    """Indices of the code cells whose source draws a figure."""
    return [i for i, cell in enumerate(cells) if _draws(cell)]


def _opening_problem(cells: list[dict[str, Any]]) -> list[str]:
    first = cells[0] if cells else None
    if first is None or first.get("cell_type") != "markdown" or "?" not in _source(first):
        return ["the first cell must be a markdown cell stating the question the notebook "
                "answers (a sentence ending in '?')"]
    return []


def structure_problems(cells: list[dict[str, Any]]) -> list[str]:
    """What the cells lack: the opening question, a reading after each figure cell."""
    problems = _opening_problem(cells)
    for i in figure_cells(cells):
        following = cells[i + 1] if i + 1 < len(cells) else None
        if not _explains(following):
            problems.append(f"cell {i} draws a figure but is not followed by a markdown cell "
                            "(or a cell rendering Markdown) saying what to read in it")
    return problems


def _output_kinds(cell: dict[str, Any]) -> set[str]:
    kinds: set[str] = set()
    for out in cell.get("outputs", []):
        kinds.update(out.get("data", {}))
    return kinds


def executed_problems(cells: list[dict[str, Any]]) -> list[str]:
    """:func:`structure_problems` judged on an executed notebook's outputs: each code cell with
    an ``image/png`` output must be followed by a markdown cell or by a code cell whose outputs
    hold rendered Markdown and no image."""
    problems = _opening_problem(cells)
    for i, cell in enumerate(cells):
        if cell.get("cell_type") != "code" or "image/png" not in _output_kinds(cell):
            continue
        nxt = cells[i + 1] if i + 1 < len(cells) else None
        ok = nxt is not None and (
            (nxt.get("cell_type") == "markdown" and bool(_source(nxt).strip()))
            or (nxt.get("cell_type") == "code" and "text/markdown" in _output_kinds(nxt)
                and "image/png" not in _output_kinds(nxt)))
        if not ok:
            problems.append(f"cell {i} shows a figure but the next cell says nothing about it")
    return problems


def check(path: Path) -> list[str]:
    """All problems of the notebook at ``path``, one line each."""
    problems = []
    cells = dirty_cells(path)
    if cells:
        problems.append(f"outputs committed in cells {cells}; clear them "
                        "(jupyter nbconvert --clear-output --inplace)")
    nb = json.loads(path.read_text(encoding="utf-8"))
    problems += structure_problems(nb.get("cells", []))
    return problems


def main(argv: list[str]) -> int:
    """Check every notebook under the given folders; print one line per problem."""
    bad = 0
    for folder in argv or ["notebooks"]:
        for path in sorted(Path(folder).glob("*.ipynb")):
            for problem in check(path):
                print(f"{path}: {problem}", file=sys.stderr)
                bad += 1
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
