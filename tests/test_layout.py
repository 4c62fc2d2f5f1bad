"""The package layout: vehicles are plug-ins, and the wheel is the product.

* No module outside the vehicle definitions names a built-in kind by a string literal
  (``tools/kind_literals.py``): roles, labels, channels and landing come from the model.
* A non-editable wheel installs the three packages and not ``benchmarks``, and its
  ``ltv-mpc`` runs (``--help``, ``bench --help``, ``simulate nominal --no-plots``) from a folder
  that is not the repository.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("kind_literals", ROOT / "tools/kind_literals.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_no_kind_literals_outside_vehicle_definitions() -> None:
    found = _tool().kind_literals(ROOT)
    assert found == [], "\n".join(f"{p}:{line}: {lit}" for p, line, lit in found)


def test_the_literal_finder_sees_a_comparison(tmp_path: Path) -> None:
    pkg = tmp_path / "sim"
    pkg.mkdir()
    source = '"""Docstring naming "boat" is fine."""\nif kind == "boat":\n    pass\n'
    (pkg / "x.py").write_text(source)
    assert _tool().kind_literals(tmp_path) == [("sim/x.py", 2, '"boat"')]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps",
                    "-q", "-w", str(out), str(ROOT)], check=True, capture_output=True,
                   timeout=300)
    (path,) = out.glob("ltv_mpc-*.whl")
    return path


def test_wheel_holds_the_packages_and_no_benchmarks(wheel: Path) -> None:
    tops = {name.split("/")[0] for name in zipfile.ZipFile(wheel).namelist()}
    assert {"ltv_mpc", "terminal_sets", "sim"} <= tops
    assert "benchmarks" not in tops
    names = zipfile.ZipFile(wheel).namelist()
    assert "sim/bench/bench.py" in names
    assert any(n.startswith("sim/scenarios/") and n.endswith(".toml") for n in names)


@pytest.mark.slow
def test_wheel_installs_and_runs_outside_the_repository(wheel: Path, tmp_path: Path) -> None:
    env_dir = tmp_path / "venv"
    venv.EnvBuilder(with_pip=False).create(env_dir)
    python = env_dir / "bin" / "python"
    site = subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path("
                           "'purelib'))"], check=True, capture_output=True, text=True).stdout
    # The dependencies come from this environment's site-packages as a plain path entry: its
    # .pth files (the editable install of this repository among them) are not processed.
    deps = next(p for p in map(Path, sys.path) if p.name == "site-packages" and p.is_dir())
    (Path(site.strip()) / "deps.pth").write_text(f"{deps}\n", encoding="utf-8")
    subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
                    site.strip(), str(wheel)], check=True, capture_output=True, timeout=300)
    run_dir = tmp_path / "elsewhere"
    run_dir.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def cli(*args: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([str(python), "-m", "sim.cli", *args], cwd=run_dir, env=env,
                              capture_output=True, text=True, timeout=600)

    where = subprocess.run([str(python), "-c", "import sim, ltv_mpc; print(sim.__file__, "
                            "ltv_mpc.__file__)"], cwd=run_dir, env=env, capture_output=True,
                           text=True, check=True).stdout
    assert str(ROOT) not in where and where.count(site.strip()) == 2
    no_bench = subprocess.run([str(python), "-c", "import benchmarks"], cwd=run_dir, env=env,
                              capture_output=True, text=True)
    assert no_bench.returncode != 0
    assert cli("--help").returncode == 0
    assert cli("bench", "--help").returncode == 0
    done = cli("simulate", "nominal", "--no-plots", "--quiet", "--json", "-", "--out",
               str(tmp_path / "run"))
    assert done.returncode == 0, done.stderr
    summary = json.loads(done.stdout)
    assert summary["complete"] and summary["landed"]
