"""Generated blocks of the docs: a saved JSON record rendered between two markers of a page."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any


def render_block(json_path: Path, page: Path, begin: str, end: str,
                 render: Callable[[Any], str]) -> str | None:
    """Replace the text between ``begin`` and ``end`` in ``page`` by ``render`` of the record.

    Parameters
    ----------
    json_path
        The saved record (JSON).
    page
        The Markdown page holding the markers.
    begin, end
        The markers; the block between them is replaced, the markers kept.
    render
        The record's Markdown; it raises ``KeyError``, ``TypeError`` or ``ValueError`` on a
        record it cannot render (another benchmark's, or an empty one).

    Returns
    -------
    str or None
        ``None`` once the page is written; otherwise the one-line reason it was not (the page
        is then untouched).
    """
    try:
        data = json.loads(json_path.read_text(encoding="utf-8"))
    except OSError as exc:
        return f"{json_path}: cannot read it ({exc.strerror or exc})"
    except json.JSONDecodeError as exc:
        return f"{json_path}: not JSON ({exc.msg}, line {exc.lineno})"
    try:
        text = page.read_text(encoding="utf-8")
    except OSError as exc:
        return f"{page}: cannot read it ({exc.strerror or exc})"
    head, sep, rest = text.partition(begin)
    _, sep2, tail = rest.partition(end)
    if not sep or not sep2:
        return f"{page}: expected the markers {begin} and {end}"
    try:
        block = render(data)
    except (KeyError, TypeError, ValueError, IndexError) as exc:
        return f"{json_path}: not a record this block renders ({type(exc).__name__}: {exc})"
    page.write_text(f"{head}{begin}\n{block.strip()}\n{end}{tail}", encoding="utf-8")
    return None


def writable(path: Path) -> str | None:
    """Create ``path``'s folder if needed; the one-line reason it cannot be written, or None."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return f"{path}: cannot create its folder ({exc.strerror or exc})"
    if path.exists() and path.is_dir():
        return f"{path}: is a folder, expected a file name"
    return None
