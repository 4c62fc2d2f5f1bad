"""``ltv-mpc loss-sweep``: landing and agreement against message loss."""

from __future__ import annotations

import argparse
from typing import Any

from sim.cli.argtypes import int_at_least, probabilities
from sim.cli.common import add_json, add_quiet
from sim.cli.output import Output, check_json_path, count, distance


def add_parser(sub: Any) -> None:
    """Register ``loss-sweep``."""
    p = sub.add_parser("loss-sweep", help="landing and agreement against message loss",
                       description="Run a scenario for each loss probability and network "
                       "seed, without and with acknowledgements (resend = 'ack'); print "
                       "counts and means per loss.")
    p.add_argument("scenario", nargs="?", default="wind", help="built-in name or TOML file "
                   "(default wind)")
    p.add_argument("--losses", type=probabilities, default=[0.0, 0.1, 0.3, 0.5],
                   help="comma-separated loss probabilities (default 0,0.1,0.3,0.5)")
    p.add_argument("--seeds", type=int_at_least(1), default=5,
                   help="network seeds per loss (default 5)")
    p.add_argument("--workers", type=int_at_least(1), default=2,
                   help="worker processes (default 2; 1 runs in this process)")
    add_json(p, "every run's row and the table")
    add_quiet(p)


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


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    check_json_path(args.json_path)
    io = Output(args.json_path, quiet=args.quiet)
    with io.working():
        from sim.analysis import format_table
        from sim.campaign import loss_sweep, make_executor, sweep_table
        from sim.scenario import load_scenario

        scenario = load_scenario(args.scenario)
        progress = io.progress(f"loss-sweep {scenario.name}", unit="run", every_unit=True)
        total = len(args.losses) * 2 * args.seeds
        progress.phase(f"{total} runs ({len(args.losses)} losses x none/ack x {args.seeds} "
                       f"seeds) on {args.workers} worker(s)")

        def on_row(done: int, n: int, row: dict[str, Any]) -> None:
            outcome = "landed" if row.get("landed") else (row.get("reason") or "did not land")
            progress.update(done, n, f"loss {row['loss']:g} {row['resend']} seed "
                            f"{row['seed']} {outcome}")

        try:
            rows = loss_sweep(scenario, args.losses, range(args.seeds),
                              executor=make_executor(args.workers), on_row=on_row)
        finally:
            progress.close()
        table = sweep_table(rows)
    io.write_json({"rows": rows, "table": table})
    io.say(format_table(table_rows(table)))
    return 0
