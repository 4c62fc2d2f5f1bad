"""``ltv-mpc campaign``: a seeded soak of random scenarios."""

from __future__ import annotations

import argparse
from typing import Any

from sim.cli.argtypes import int_at_least, positive_float, probability
from sim.cli.common import add_json, add_out, add_quiet
from sim.cli.interrupt import describe, exit_code
from sim.cli.output import Output, check_json_path, count, prepare_out_dir


def add_parser(sub: Any) -> None:
    """Register ``campaign``."""
    p = sub.add_parser("campaign", help="seeded soak of random scenarios",
                       description="Run N random scenarios drawn from a seed; write "
                       "campaign.csv (one row per run), scenarios/run-NNNN.toml and "
                       "summary.json.")
    p.add_argument("--runs", type=int_at_least(1), required=True, help="number of runs")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="campaign seed (default 0)")
    add_out(p, "runs/campaign-<seed>-<time>/")
    p.add_argument("--workers", type=int_at_least(1), default=2,
                   help="worker processes (default 2; 1 runs in this process)")
    p.add_argument("--duration", type=positive_float, default=20.0,
                   help="simulated seconds per run (default 20)")
    p.add_argument("--max-wind", type=positive_float, default=8.0,
                   help="largest wind acceleration, m/s^2 (default 8)")
    p.add_argument("--max-loss", type=probability, default=0.3,
                   help="largest message-loss probability (default 0.3)")
    p.add_argument("--resend", choices=("none", "ack"), default="none",
                   help="agreement mechanism under loss (default none, the paper's)")
    add_json(p, "the campaign summary")
    add_quiet(p)


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    check_json_path(args.json_path, created=[args.out] if args.out is not None else [])
    if args.out is not None and not args.force:  # checked before the library is imported
        prepare_out_dir(args.out, force=False, own_files=())
    from sim.campaign import CAMPAIGN_FILES, CAMPAIGN_GLOBS, default_campaign_dir

    out = args.out if args.out is not None else default_campaign_dir(args.seed)
    prepare_out_dir(out, force=args.force, own_files=CAMPAIGN_FILES, own_globs=CAMPAIGN_GLOBS)
    io = Output(args.json_path, quiet=args.quiet)
    with io.working():
        from sim.campaign import CampaignConfig, make_executor, run_campaign

        config = CampaignConfig(runs=args.runs, seed=args.seed, duration=args.duration,
                                max_wind=args.max_wind, max_loss=args.max_loss,
                                resend=args.resend)
        progress = io.progress(f"campaign seed {args.seed}", unit="run", every_unit=True)
        progress.phase(f"{args.runs} runs of {args.duration:g} s on {args.workers} worker(s)")

        def on_row(done: int, total: int, row: dict[str, Any]) -> None:
            outcome = "landed" if row["landed"] else (row["reason"] or "did not land")
            progress.update(done, total, f"run {row['run']} {outcome}")

        try:
            result = run_campaign(config, out_dir=out, executor=make_executor(args.workers),
                                  on_row=on_row)
        except KeyboardInterrupt as exc:
            progress.close()
            left = (f"the completed rows and an incomplete summary are saved in {out}"
                    if (out / "summary.json").exists() else "nothing was saved")
            io.error(f"{describe(exc)} ({left})")
            raise SystemExit(exit_code(exc)) from None
        progress.close()
    s = result.summary
    io.write_json(s)
    io.say(f"campaign seed {args.seed}: {count(s['landed'], s['runs_done'], 'landed')}, "
           f"{s['errors']} errors, {s['fallback_steps']} fallback steps; outputs in {out}")
    return 0
