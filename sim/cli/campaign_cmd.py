"""``ltv-mpc campaign`` and ``ltv-mpc loss-sweep``, and the executor flags they share.

``ltv-mpc campaign --runs N --seed S [--out DIR] [--executor serial|processes|dask]
[--workers W] [--scheduler tcp://host:8786] [--save-trajectories] [--quiet] [--json FILE|-]``
    A seeded soak of random scenarios (:mod:`sim.campaign`), stored run by run in ``DIR``.
``ltv-mpc campaign --resume DIR``
    Run only the runs missing from ``DIR`` (after a kill), with the config stored there.
``ltv-mpc loss-sweep [SCENARIO] [--losses 0,0.1,...] [--seeds K]``
    Landing rate, messages and theta disagreement per loss probability, without and with the
    acknowledgement mechanism: the sweep of ``network.loss`` x ``network.resend``.

Progress goes to stderr (a tqdm bar, ``--quiet`` silences it); with ``--json -`` stdout holds
the JSON document only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from sim.cli.argtypes import int_at_least, positive_float, probabilities, probability
from sim.cli.common import add_json, add_out
from sim.cli.output import Output, check_json_path, count, distance, prepare_out_dir


def add_executor_args(parser: argparse.ArgumentParser) -> None:
    """``--workers``, ``--executor``, ``--scheduler``, ``--quiet``."""
    parser.add_argument("--workers", type=int_at_least(1), default=2,
                        help="worker processes (default 2; 1 runs in this process unless "
                        "--executor says otherwise)")
    parser.add_argument("--executor", choices=("serial", "processes", "dask"),
                        help="where the runs go (default dask for several workers or with a "
                        "scheduler, serial for one)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="a running Dask scheduler, tcp://host:8786 (default "
                        "$DASK_SCHEDULER_ADDRESS, else a LocalCluster)")
    parser.add_argument("--quiet", action="store_true", help="no progress bar on stderr")


def executor_from(args: argparse.Namespace) -> Any:
    """The executor the flags ask for."""
    from sim.campaign import make_executor

    return make_executor(args.workers, executor=args.executor, scheduler=args.scheduler)


def write_json(doc: Any, target: str | None) -> None:
    """Write ``doc`` to ``target`` (a path, ``'-'`` for stdout, ``None`` for nowhere)."""
    from sim.results import dumps_json

    if target is None:
        return
    text = dumps_json(doc, indent=2)
    if target == "-":
        sys.stdout.write(text + "\n")
    else:
        Path(target).write_text(text + "\n", encoding="utf-8")


#: What a campaign writes in its folder (removed by --force; anything else stays).
CAMPAIGN_FILES = ("summary.json", ".summary.json.tmp", "campaign.csv", "store.json")
CAMPAIGN_GLOBS = ("rows/part-*.parquet", "rows/.pending-*.jsonl", "scenarios/run-*.toml",
                  "trajectories/run-*.npz")

_CONFIG_FLAGS = ("runs", "seed", "duration", "max_wind", "max_loss", "resend", "max_groups",
                 "max_landers", "solver")


def add_campaign(sub: Any) -> None:
    """Register ``campaign``."""
    camp = sub.add_parser("campaign", help="seeded soak of random scenarios (resumable)",
                          description="Seeded random scenarios (positions, winds on landers "
                          "and platforms, lossy networks, solver faults; with --max-groups and "
                          "--max-landers, fleets), run on processes or Dask and stored as they "
                          "finish; --resume runs the missing ones.")
    camp.add_argument("--runs", type=int_at_least(1), help="number of runs")
    camp.add_argument("--seed", type=int_at_least(0), help="campaign seed (default 0)")
    add_out(camp, "runs/campaign-<seed>-<time>/")
    camp.add_argument("--resume", type=Path, metavar="DIR",
                      help="run the runs missing from DIR with the config stored there")
    camp.add_argument("--duration", type=positive_float,
                      help="simulated seconds per run (default 20)")
    camp.add_argument("--max-wind", type=positive_float,
                      help="largest wind acceleration, m/s^2 (default 8)")
    camp.add_argument("--max-loss", type=probability,
                      help="largest message-loss probability (default 0.3)")
    camp.add_argument("--resend", choices=("none", "ack"),
                      help="agreement mechanism under loss (default none, the paper's)")
    camp.add_argument("--max-groups", type=int_at_least(1),
                      help="most boats per run, each with its own landers (default 1, at most 8)")
    camp.add_argument("--max-landers", type=int_at_least(1),
                      help="most quadcopters per boat, on pads 1 m apart (default 1, at most 4)")
    camp.add_argument("--solver", metavar="NAME",
                      help="QP backend of every run (default osqp_ipm; `ltv-mpc simulate "
                           "--solver` takes the same names)")
    camp.add_argument("--save-trajectories", action="store_true",
                      help="also store each run's arrays (trajectories/run-NNNNNN.npz)")
    add_executor_args(camp)
    add_json(camp, "the campaign summary")


def run_campaign_command(args: argparse.Namespace) -> int:
    """``ltv-mpc campaign``."""
    # output locations first: before the library is imported, so a bad one costs nothing
    check_json_path(args.json_path, created=[args.out] if args.out is not None else [])
    if args.out is not None and args.resume is None:
        prepare_out_dir(args.out, force=args.force, own_files=CAMPAIGN_FILES,
                        own_globs=CAMPAIGN_GLOBS)
    from ltv_mpc.errors import ConfigError, renamed
    from sim.campaign import CampaignConfig, default_campaign_dir, resume_config, run_campaign

    given = [f for f in _CONFIG_FLAGS if getattr(args, f) is not None]
    if args.resume is not None:
        if given or args.out is not None:
            raise ConfigError(f"--resume: got --{given[0].replace('_', '-') if given else 'out'}"
                              ", expected no campaign flags (the config is stored in DIR)")
        out = args.resume
        config = resume_config(out)
    else:
        if args.runs is None:
            raise ConfigError("--runs: missing, expected the number of runs (or --resume DIR)")
        try:
            config = CampaignConfig(**{f: getattr(args, f) for f in given})
        except ConfigError as exc:  # the config's field, named as the flag the user typed
            raise ConfigError(renamed(str(exc), {f: f"--{f.replace('_', '-')}"
                                                 for f in given})) from None
        out = args.out if args.out is not None else default_campaign_dir(config.seed)
    io = Output(args.json_path, quiet=args.quiet)
    with io.working(), executor_from(args) as executor:
        result = run_campaign(config, out_dir=out, executor=executor,
                              progress=not args.quiet, resume=args.resume is not None,
                              save_trajectories=args.save_trajectories)
    s = result.summary
    io.write_json(s)
    again = (f"; {result.recomputed} runs recomputed, {s['runs_done'] - result.recomputed} kept"
             if args.resume is not None else "")
    if result.set_aside:
        again += (f" (damaged, set aside: "
                  f"{', '.join(str(p.relative_to(out)) for p in result.set_aside)})")
    landers = (f" ({count(s['landers_landed'], s['landers'], 'landers landed')}, "
               f"{s['touchdowns_off_platform']} off a platform, {s['hard_landings']} hard, "
               f"{s['landers_airborne']} airborne)" if s["landers"] != s["runs_done"] else
               f" ({s['touchdowns_off_platform']} off a platform, {s['hard_landings']} hard, "
               f"{s['landers_airborne']} airborne)")
    io.say(f"campaign seed {config.seed}: {count(s['landed'], s['runs_done'], 'landed')}"
           f"{landers}, {s['errors']} errors, {s['fallback_steps']} fallback steps{again}; "
           f"outputs in {out}")
    return 0


def add_loss_sweep(sub: Any) -> None:
    """Register ``loss-sweep``."""
    sweep = sub.add_parser("loss-sweep", help="landing and agreement against message loss")
    sweep.add_argument("scenario", nargs="?", default="wind", help="built-in or TOML file "
                       "(default wind)")
    sweep.add_argument("--losses", type=probabilities, default=[0.0, 0.1, 0.3, 0.5],
                       help="comma-separated loss probabilities (default 0,0.1,0.3,0.5)")
    sweep.add_argument("--seeds", type=int_at_least(1), default=5,
                       help="network seeds per loss (default 5)")
    add_executor_args(sweep)
    add_json(sweep, "the rows and the table")


def run_loss_sweep_command(args: argparse.Namespace) -> int:
    """``ltv-mpc loss-sweep``."""
    check_json_path(args.json_path, created=[])
    from sim.analysis import format_table
    from sim.campaign import loss_sweep, sweep_table
    from sim.scenario import load_scenario

    io = Output(args.json_path, quiet=args.quiet)
    with io.working():
        scenario = load_scenario(args.scenario)
        with executor_from(args) as executor:
            rows = loss_sweep(scenario, args.losses, range(args.seeds), executor=executor,
                              progress=not args.quiet)
    table = sweep_table(rows)
    io.write_json({"rows": rows, "table": table})
    io.say(format_table(table_rows(table)))
    return 0


def table_rows(table: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The sweep table for people: counts as ``"5/5"``, distances rounded with their unit."""
    return [{"loss": f"{t['loss']:g}", "resend": t["resend"],
             "landed": count(t["landed"], t["runs"], "").strip(),
             "rendezvous": count(t["rendezvous"], t["runs"], "").strip(),
             "messages (mean)": f"{t['messages']:.1f}",
             "max disagreement (mean)": distance(_finite(t["disagreement_max_m"]), "n/a"),
             "disagreement steps (mean)": f"{t['disagreement_steps']:.1f}",
             "final disagreement (mean)": distance(_finite(t["disagreement_final_m"]), "n/a")}
            for t in table]


def _finite(value: float) -> float | None:
    return value if value == value else None
