"""``ltv-mpc sweep SCENARIO --param PATH=VALUES [--param ...] --seeds K``.

Runs the grid of the parameters times the seeds (:mod:`sim.campaign.sweep`), each point a
scenario derived from the file and validated before anything runs, stored run by run in the
output folder (resumable with ``--resume DIR``); writes ``table.json`` (one row per point)
and ``sweep.png`` (curves for one parameter, heat maps for two: landing rate, theta updates,
messages against periodic, worst step time) and prints the table.
"""

from __future__ import annotations

import argparse
import datetime
import math
import sys
from pathlib import Path
from typing import Any

from sim.cli.argtypes import int_at_least
from sim.cli.campaign_cmd import add_executor_args, executor_from, write_json


def add_sweep(sub: Any) -> None:
    """Register ``sweep``."""
    sweep = sub.add_parser("sweep", help="grid of derived scenarios times seeds (resumable)")
    sweep.add_argument("scenario", nargs="?", help="built-in or TOML file")
    sweep.add_argument("--param", action="append", default=[], metavar="PATH=VALUES",
                       help="a swept field and its values: start:stop:step (stop included) "
                       "or a comma-separated list, e.g. wind.acceleration=0:12:1, "
                       "epsilon=0.05,0.1,0.2, network.resend=none,ack (repeatable)")
    sweep.add_argument("--seeds", type=int_at_least(1), default=1,
                       help="seeds per point, 0..K-1 (added to the scenario's network, gust "
                       "and fault seeds; default 1)")
    sweep.add_argument("--out", type=Path, help="output folder (default runs/sweep-<name>-<time>/)")
    sweep.add_argument("--resume", type=Path, metavar="DIR",
                       help="run the runs missing from DIR (scenario, --param, --seeds as "
                       "stored there)")
    sweep.add_argument("--save-trajectories", action="store_true",
                       help="also store each run's arrays")
    sweep.add_argument("--no-plots", action="store_true", help="skip sweep.png")
    add_executor_args(sweep)
    sweep.add_argument("--json", dest="json_path", help="also write the table to FILE "
                       "('-' for stdout)")


#: The table's shares of runs, and how the printed table names them as counts.
_SHARES = {"landing_rate": "landed", "rendezvous_rate": "rendezvous",
           "all_qps_solved": "all QPs solved"}


def counted(table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The per-point table for people: each share of runs as a count, ``landed 2/3``."""
    def cell(key: str, value: Any, runs: int) -> Any:
        if key not in _SHARES:
            return value
        return f"{round(value * runs)}/{runs}" if math.isfinite(value) else "no runs"

    return [{_SHARES.get(k, k): cell(k, v, int(row["runs"])) for k, v in row.items()}
            for row in table]


def run_sweep_command(args: argparse.Namespace) -> int:
    """``ltv-mpc sweep``."""
    from sim.cli.output import check_json_path

    check_json_path(args.json_path, created=[args.out] if args.out is not None else [])
    from ltv_mpc.errors import ConfigError
    from sim.analysis import format_table
    from sim.campaign.store import read_meta
    from sim.campaign.sweep import (
        parse_param,
        plot_sweep,
        random_sources,
        run_sweep,
        scenario_of,
        sweep_items,
    )
    from sim.scenario import load_scenario

    if args.resume is not None:
        if args.scenario or args.param or args.out is not None:
            raise ConfigError("--resume: got a scenario, --param or --out, expected none "
                              "(they are stored in DIR)")
        scenario, params, seeds = scenario_of(read_meta(args.resume))
        out = args.resume
    else:
        if not args.scenario:
            raise ConfigError("scenario: missing, expected a built-in name or a TOML file")
        if not args.param:
            raise ConfigError("--param: missing, expected at least one PATH=VALUES")
        scenario = load_scenario(args.scenario)
        params = [parse_param(p) for p in args.param]
        seeds = list(range(args.seeds))
        sweep_items(scenario, params, seeds)  # validates every point before anything runs
        stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
        out = args.out if args.out is not None else Path("runs") / f"sweep-{scenario.name}-{stamp}"
    if len(seeds) > 1 and not random_sources(scenario):
        print(f"ltv-mpc: note: {scenario.name} has no random source (perfect network, no "
              "[[gust]], no [faults]): every seed gives the same run", file=sys.stderr)
    with executor_from(args) as executor:
        result = run_sweep(scenario, params, seeds, out_dir=out, executor=executor,
                           progress=not args.quiet, resume=args.resume is not None,
                           save_trajectories=args.save_trajectories)
    for part in result.set_aside:
        print(f"ltv-mpc: note: {part.relative_to(out)} was damaged: set aside, its runs "
              "computed again", file=sys.stderr)
    paths = [p.path for p in params]
    if not args.no_plots:
        plot_sweep(result.table, paths, out / "sweep.png")
    write_json({"params": [[p.path, list(p.values)] for p in params], "seeds": seeds,
                "table": result.table}, args.json_path)
    if args.json_path != "-":
        print(format_table(counted(result.table)))
        print(f"{len(result.rows)} runs; outputs in {out}")
    return 0
