"""Start-up cost of a command-line run: ``python -m sim.bench.startup``.

Times, in one run and interleaved so that both see the same machine state, the wall time of

reference
    ``python -c "import numpy, scipy, osqp, clarabel, numba, matplotlib"`` (the floor: the
    imports any run pays);
simulate
    ``ltv-mpc simulate nominal --no-plots`` (the whole command, 35 closed-loop steps), with the
    seconds numba spends compiling inside it (numba's ``numba:compile`` events, outermost
    only; loading a kernel from numba's disk cache is not compiling);

after one untimed warm-up of each (so the kernel cache exists: the second run of a user, not the
first after install). Each figure is the median over ``--runs``. ``--before PYTHON`` times the
same two commands with another interpreter too (e.g. a checkout of an older commit in its own
virtualenv), in the same loop. Prints one JSON object, ``{"startup": {...}}``; the benchmark
(``ltv-mpc bench``) can embed :func:`startup_record` in its JSON.

The targets of issue 14 are part of the record: at most :data:`MAX_COMPILE_S` seconds of
compilation, and a simulate at most :data:`MAX_RATIO` times the reference.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sim.cli.argtypes import int_at_least

#: Target of issue 14: seconds of compilation in a warm ``simulate nominal --no-plots``.
MAX_COMPILE_S = 0.5
#: Target of issue 14: warm ``simulate`` wall time over the reference imports' wall time.
MAX_RATIO = 2.5
REFERENCE = "import numpy, scipy, osqp, clarabel, numba, matplotlib"
SIMULATE = ("simulate", "nominal", "--no-plots")

#: Runs ``sim.cli.main`` with a numba compile-event recorder; writes the compile seconds and
#: the compiled functions as JSON to the file named by its first argument.
_PROBE = """
import json, sys
from numba.core import event
recorder = event.RecordingListener()
event.register("numba:compile", recorder)
from sim.cli import main
code = main(sys.argv[2:])
depth, start, total, names = 0, 0.0, 0.0, []
for stamp, ev in recorder.buffer:
    if ev.is_start:
        if depth == 0:
            start = stamp
            names.append(ev.data["dispatcher"].py_func.__qualname__)
        depth += 1
    else:
        depth -= 1
        if depth == 0:
            total += stamp - start
with open(sys.argv[1], "w") as handle:
    json.dump({"compile_s": total, "compiled": names, "exit_code": code}, handle)
"""


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               MPLBACKEND="Agg")
    return env


def _timed(argv: Sequence[str], cwd: str) -> float:
    start = time.perf_counter()
    subprocess.run(argv, cwd=cwd, env=_env(), check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    return time.perf_counter() - start


def _simulate(python: str, cwd: str) -> tuple[float, dict[str, Any]]:
    report = Path(cwd) / "probe.json"
    out = tempfile.mkdtemp(prefix="run-", dir=cwd)  # a new, empty --out for every run
    wall = _timed([python, "-c", _PROBE, str(report), *SIMULATE, "--out", out], cwd)
    data: dict[str, Any] = json.loads(report.read_text())
    if data["exit_code"] != 0:
        raise RuntimeError(f"{python}: simulate exited with {data['exit_code']}")
    return wall, data


def startup_record(runs: int = 5, before: str | None = None) -> dict[str, Any]:
    """Measure the start-up figures (module doc).

    Parameters
    ----------
    runs
        Timed runs of each command (after one warm-up each), >= 1.
    before
        Another Python interpreter to time the same commands with, or ``None``.

    Returns
    -------
    dict
        ``{"after": {...}, "before": {...} or None, "targets": {...}, "machine": {...}}``;
        each side holds the medians ``reference_s``, ``simulate_s``, ``compile_s``, their
        ``ratio``, the functions compiled in the last run and the raw samples.
    """
    pythons = {"after": sys.executable, **({"before": before} if before else {})}
    samples: dict[str, dict[str, list[float]]] = {
        side: {"reference_s": [], "simulate_s": [], "compile_s": []} for side in pythons}
    compiled: dict[str, list[str]] = {}
    # cwd outside any checkout: `python -c` puts the cwd first on sys.path
    with tempfile.TemporaryDirectory(prefix="ltv-mpc-startup-") as cwd:
        for run in range(runs + 1):
            for side, python in pythons.items():
                reference = _timed([python, "-c", REFERENCE], cwd)
                wall, data = _simulate(python, cwd)
                if run == 0:  # warm-up
                    continue
                samples[side]["reference_s"].append(reference)
                samples[side]["simulate_s"].append(wall)
                samples[side]["compile_s"].append(float(data["compile_s"]))
                compiled[side] = list(data["compiled"])
    sides: dict[str, Any] = {}
    for side, values in samples.items():
        medians = {name: statistics.median(v) for name, v in values.items()}
        ratio = medians["simulate_s"] / medians["reference_s"]
        sides[side] = {**medians, "ratio": ratio, "compiled": compiled[side],
                       "samples": values, "python": pythons[side],
                       "meets_targets": (medians["compile_s"] <= MAX_COMPILE_S
                                         and ratio <= MAX_RATIO)}
    return {"command": "ltv-mpc " + " ".join(SIMULATE), "reference": f"python -c {REFERENCE!r}",
            "runs": runs, "after": sides["after"], "before": sides.get("before"),
            "targets": {"compile_s_max": MAX_COMPILE_S, "ratio_max": MAX_RATIO},
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "cpus": os.cpu_count(), "load_average": _load()}}


def _load() -> list[float] | None:
    try:
        return list(os.getloadavg())
    except OSError:  # pragma: no cover - not on every platform
        return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m sim.bench.startup``; prints ``{"startup": {...}}``."""
    parser = argparse.ArgumentParser(prog="python -m sim.bench.startup",
                                     description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int_at_least(1), default=5,
                        help="timed runs of each command (default 5)")
    parser.add_argument("--before", metavar="PYTHON",
                        help="also time another interpreter (e.g. an older checkout's venv)")
    parser.add_argument("--json", metavar="FILE", help="also write the record to FILE")
    args = parser.parse_args(argv)
    record = {"startup": startup_record(args.runs, args.before)}
    text = json.dumps(record, indent=2)
    if args.json:
        Path(args.json).write_text(text + "\n")
    sys.stdout.write(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
