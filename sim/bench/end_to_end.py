"""The ``end_to_end`` record: process wall time of a whole run, ours against the IPOPT baseline.

Ours is ``ltv-mpc simulate SCENARIO --no-plots`` (the command a user runs: interpreter start,
imports, compiled-kernel and terminal-set caches loaded, the closed loop, the files written).
The baseline is a process running :class:`sim.bench.baselines.IpoptNMPC`'s single-agent closed
loop (``python -m sim.bench.end_to_end SCENARIO --steps K``) for every vehicle of the scenario,
``K`` steps each, ``K`` the steps of our run. Each command runs once untimed first (warm caches:
numba's, the terminal sets', the file system's), then ``runs`` times, the two interleaved; the
record gives the median wall times and their ratio.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def timed(command: Sequence[str], env: dict[str, str] | None, timeout_s: float) -> float:
    """Wall time of one process, in seconds.

    Raises
    ------
    RuntimeError
        When the process exits with a non-zero code (its last stderr line quoted).
    """
    t0 = time.perf_counter()
    proc = subprocess.run(list(command), capture_output=True, text=True, env=env,
                          timeout=timeout_s, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{command[0]} exited with {proc.returncode}: {last[:200]}")
    return wall


def interleaved_walls(commands: dict[str, Callable[[int], list[str]]], runs: int, *,
                      env: dict[str, str] | None = None, timeout_s: float = 600.0,
                      ) -> dict[str, list[float]]:
    """One untimed warm-up of each command, then ``runs`` rounds of all of them in turn.

    Parameters
    ----------
    commands
        By name, a function of the run index giving the command line (e.g. a fresh ``--out``).
    runs
        Timed rounds.
    """
    for make in commands.values():
        timed(make(-1), env, timeout_s)
    walls: dict[str, list[float]] = {name: [] for name in commands}
    for r in range(runs):
        for name, make in commands.items():
            walls[name].append(timed(make(r), env, timeout_s))
    return walls


def wall_record(walls: dict[str, list[float]], ours: str, baseline: str) -> dict[str, Any]:
    """Median wall times and the ratio ``baseline / ours`` (the speed-up of the whole run)."""
    med = {name: float(np.median(v)) for name, v in walls.items()}
    return {"runs": len(walls[ours]), "wall_s": {n: {"median": med[n], "all": list(v)}
                                                 for n, v in walls.items()},
            "speedup": med[baseline] / med[ours] if med[ours] > 0 else None,
            "ours": ours, "baseline": baseline}


def end_to_end_record(scenario_name: str, scenario_path: str, steps: int, runs: int, *,
                      env: dict[str, str] | None = None) -> dict[str, Any]:
    """``ltv-mpc simulate SCENARIO --no-plots`` against the IPOPT closed-loop process.

    Parameters
    ----------
    scenario_name
        What ``ltv-mpc simulate`` is given (a built-in name or a TOML file).
    scenario_path
        The scenario (a TOML file or name) for the baseline's process.
    steps
        Steps of the baseline's loop per vehicle (the steps of our run).
    runs
        Timed runs of each, interleaved.
    env
        The processes' environment (BLAS pinned).
    """
    exe = Path(sys.executable)
    cli = exe.with_name("ltv-mpc")
    ours = [str(cli)] if cli.exists() else [str(exe), "-m", "sim.cli"]
    with tempfile.TemporaryDirectory(prefix="ltv-mpc-e2e-") as tmp:
        commands: dict[str, Callable[[int], list[str]]] = {
            "simulate": lambda r: [*ours, "simulate", scenario_name, "--no-plots",
                                   "--out", str(Path(tmp) / f"run{r + 1}")],
            "ipopt_loop": lambda r: [str(exe), "-m", "sim.bench.end_to_end", scenario_path,
                                     "--steps", str(steps)],
        }
        walls = interleaved_walls(commands, runs, env=env)
    record = wall_record(walls, "simulate", "ipopt_loop")
    record.update({"steps_per_vehicle": steps, "scenario": scenario_name,
                   "note": "process wall times, warm caches (one untimed run of each first), "
                           "the runs interleaved; the baseline runs IPOPT's single-agent loop "
                           "for every vehicle of the scenario, the same steps each"})
    return record


def ipopt_loop(scenario: Any, steps: int) -> dict[str, Any]:
    """IPOPT's closed loop for every vehicle of ``scenario``, ``steps`` steps each."""
    from sim.bench.baselines import closed_loop
    from sim.bench.bench import BenchConfig, ipopt_baselines, single_agent_setups

    cfg = BenchConfig(scenario=scenario, backends=("osqp",), horizons=(10,),
                      single_steps=steps, scaling_steps=1)
    out = {}
    for setup in single_agent_setups(scenario):
        ctrl = ipopt_baselines(cfg, setup, tolerances=(1e-8,))["ipopt_nmpc"]
        run = closed_loop(ctrl, setup.model, setup.x0, setup.theta, steps=steps,
                          dt=scenario.dt)
        out[setup.kind] = int(np.sum(run.success))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m sim.bench.end_to_end SCENARIO --steps K``: the baseline's whole run."""
    from sim.scenario import load_scenario

    p = argparse.ArgumentParser(prog="python -m sim.bench.end_to_end")
    p.add_argument("scenario", help="built-in scenario name or TOML file")
    p.add_argument("--steps", type=int, required=True, help="closed-loop steps per vehicle")
    args = p.parse_args(argv)
    solved = ipopt_loop(load_scenario(args.scenario), args.steps)
    sys.stderr.write(json.dumps({"solved_steps": solved}) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
