"""Regenerate the README's figures under docs/: `make docs-figures`.

Runs the built-in `nominal` and `wind` scenarios with the public API and draws the paper's top
view (Fig. 2) of `nominal` and the perspective view with wind arrows (Fig. 4) of `wind`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sim.analysis import run_figures
from sim.runner import run_scenario
from sim.scenario import load_scenario


def main(argv: list[str]) -> int:
    """Write docs/nominal-topview.png and docs/wind-perspective.png."""
    out = Path(argv[0] if argv else "docs")
    for name, figure in (("nominal", "topview"), ("wind", "perspective")):
        result = run_scenario(load_scenario(name))
        for path in run_figures(result, out, names=(figure,)):
            print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
