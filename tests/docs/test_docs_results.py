"""The README's results block and docs/results.md are what the saved JSON renders to."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _tool():
    spec = importlib.util.spec_from_file_location("docs_results", ROOT / "tools/docs_results.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_readme_block_matches_saved_json() -> None:
    tool = _tool()
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    block = readme.split(tool.BEGIN, 1)[1].split("\n", 1)[1].split(tool.END, 1)[0]
    assert block == tool.readme_block(), "README results are stale: run `make docs-results`"


def test_every_case_is_saved_and_rendered() -> None:
    tool = _tool()
    table = tool.scenario_table()
    for stem, *_ in tool.CASES:
        summary = json.loads((tool.RESULTS / f"{stem}.json").read_text(encoding="utf-8"))
        row = next(line for line in table.splitlines() if line.startswith("| `"
                   + summary["scenario"]) and (stem != "wind-capped") == ("capped" not in line))
        assert f"| {summary['theta_updates']} |" in row


def test_missing_values_read_as_words() -> None:
    tool = _tool()
    assert tool._offset({"touchdown": False}) == "did not touch down"
    assert tool._seconds(None, "none") == "none"
    assert tool._offset({"touchdown": True, "landed": False, "landing_offset_xy": 1.234}) \
        == "123.4 cm, off the platform"
