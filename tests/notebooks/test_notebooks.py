"""Execute every analysis notebook in fast mode and check its figures and errors."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

NOTEBOOKS = Path(__file__).resolve().parents[2] / "notebooks"

#: Figures (``image/png`` outputs) each notebook is meant to produce.
FIGURES = {
    "01_paper_reproduction.ipynb": 9,
    "02_terminal_sets.ipynb": 2,
    "03_timing.ipynb": 3,
    "04_communication.ipynb": 2,
    "05_envelope.ipynb": 2,
}

CHECK_KERNEL = "import sys\nprint(sys.prefix)"


def _outputs(nb, kind):
    return [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])
            if o.get("output_type") == kind]


def test_every_notebook_is_listed():
    assert sorted(p.name for p in NOTEBOOKS.glob("*.ipynb")) == sorted(FIGURES)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(FIGURES))
def test_notebook_runs_in_fast_mode(name, tmp_path, monkeypatch):
    monkeypatch.setenv("LTV_MPC_FAST", "1")
    monkeypatch.setenv("LTV_MPC_CACHE", os.environ.get("LTV_MPC_CACHE",
                                                       str(tmp_path / "cache")))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    # The kernelspec's argv starts with "python": jupyter_client replaces it by sys.executable.
    monkeypatch.setenv("PATH", os.pathsep.join([str(Path(sys.executable).parent),
                                                os.environ.get("PATH", "")]))
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    nb.cells.append(nbformat.v4.new_code_cell(CHECK_KERNEL))
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=300,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute(cwd=str(tmp_path))

    errors = _outputs(nb, "error")
    assert not errors, [f"{e['ename']}: {e['evalue']}" for e in errors]
    kernel_prefix = "".join(o.get("text", "") for o in nb.cells[-1].outputs).strip()
    assert Path(kernel_prefix) == Path(sys.prefix), "the kernel runs another environment"
    images = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.outputs
              if "image/png" in o.get("data", {})]
    assert len(images) >= FIGURES[name], f"{len(images)} figures, expected {FIGURES[name]}"
