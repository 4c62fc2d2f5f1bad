"""The ``ltv-mpc`` command line.

``ltv-mpc simulate NAME|FILE [--solver S] [--terminal T] [--out DIR] [--json FILE] [--no-plots]``
    Run a scenario in closed loop and write its outputs (see :mod:`sim.results`).
``ltv-mpc scenarios [--show NAME]``
    List the built-in scenarios, or print one as TOML.
``ltv-mpc campaign``, ``ltv-mpc loss-sweep`` (:mod:`sim.cli.campaign_cmd`), ``ltv-mpc sweep``
(:mod:`sim.cli.sweep`), ``ltv-mpc envelope`` (:mod:`sim.cli.envelope`)
    Seeded campaigns (resumable), parameter sweeps and the disturbance envelope
    (:mod:`sim.campaign`).
``ltv-mpc terminal ...``, ``ltv-mpc bench ...``
    Terminal-set report and timing benchmark (other packages; imported on use).

A user error (bad flag, bad scenario) prints one line ``ltv-mpc: error: <message>`` on stderr
and exits with code 2, without a traceback. A run that fails (non-finite plant state) prints
one line and exits with code 1, its outputs up to the failure written; Ctrl-C exits with 130.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NoReturn

from ltv_mpc.errors import LtvMpcError, SimulationError
from sim.cli import campaign_cmd
from sim.cli import envelope as envelope_cmd
from sim.cli import sweep as sweep_cmd

PROG = "ltv-mpc"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line on stderr and exit code 2."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{PROG}: error: {message}\n")
        raise SystemExit(2)


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog=PROG, description="Event-triggered distributed MPC "
                     "rendezvous of a quadcopter landing on a boat.")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="run a scenario in closed loop")
    sim.add_argument("scenario", help="built-in name or TOML file")
    sim.add_argument("--solver", help="QP solver (overrides the scenario)")
    sim.add_argument("--terminal", choices=("ellipsoid", "polytope", "none"),
                     help="terminal constraint (overrides the scenario)")
    sim.add_argument("--out", type=Path, help="output directory (default runs/<name>-<time>/)")
    sim.add_argument("--json", dest="json_path",
                     help="also write the summary to FILE ('-' for stdout)")
    sim.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    scen = sub.add_parser("scenarios", help="list the built-in scenarios")
    scen.add_argument("--show", metavar="NAME", help="print a scenario (or a file) as TOML")
    campaign_cmd.add_campaign(sub)
    campaign_cmd.add_loss_sweep(sub)
    sweep_cmd.add_sweep(sub)
    envelope_cmd.add_envelope(sub)
    sub.add_parser("terminal", help="terminal-set report", add_help=False)
    sub.add_parser("bench", help="timing benchmark", add_help=False)
    return parser


def _simulate(args: argparse.Namespace) -> int:
    from sim.results import dumps_json
    from sim.runner import default_out_dir, run_scenario
    from sim.scenario import load_scenario

    scenario = load_scenario(args.scenario)
    out = args.out if args.out is not None else default_out_dir(scenario.name)
    result = run_scenario(scenario, solver=args.solver, terminal=args.terminal, out_dir=out,
                          progress=True)
    if not args.no_plots:
        from sim.plots import plot_run

        plot_run(out)
    text = dumps_json(result.summary, indent=2)
    if args.json_path == "-":
        print(text)
    elif args.json_path:
        Path(args.json_path).write_text(text + "\n", encoding="utf-8")
    s = result.summary
    if args.json_path != "-":
        print(f"{s['scenario']}: rendezvous={s['rendezvous']} at {s['rendezvous_time']} s, "
              f"landed={s['landed']} (offset {s['landing_offset_xy']} m), "
              f"messages {s['messages_sent']} vs periodic {s['messages_periodic']}; "
              f"outputs in {out}")
    return 0


def _scenarios(args: argparse.Namespace) -> int:
    from sim.scenario import builtin_names, dumps, load_scenario

    if args.show:
        sys.stdout.write(dumps(load_scenario(args.show)))
        return 0
    for name in builtin_names():
        print(name)
    return 0


_COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "simulate": _simulate, "scenarios": _scenarios,
    "campaign": campaign_cmd.run_campaign_command,
    "loss-sweep": campaign_cmd.run_loss_sweep_command,
    "sweep": sweep_cmd.run_sweep_command, "envelope": envelope_cmd.run_envelope_command}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ltv-mpc``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("terminal", "bench"):
        return _delegate(argv[0], argv[1:])
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad flag (2, one line already printed)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    try:
        return _COMMANDS[args.command](args)
    except SimulationError as exc:
        print(f"{PROG}: run failed: {exc} (the steps up to the failure are saved)",
              file=sys.stderr)
        return 1
    except (LtvMpcError, FileNotFoundError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted (completed steps and an incomplete summary are saved)",
              file=sys.stderr)
        return 130


def _delegate(command: str, rest: list[str]) -> int:
    run: Callable[[list[str]], int]
    try:
        if command == "terminal":
            from terminal_sets.report import terminal_command

            run = terminal_command
        else:
            from sim.bench.bench import bench_command

            run = bench_command
    except ImportError as exc:
        print(f"{PROG}: error: '{command}' is not available: {exc}", file=sys.stderr)
        return 2
    try:
        return int(run(rest))
    except (LtvMpcError, FileNotFoundError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2

if __name__ == "__main__":
    raise SystemExit(main())
