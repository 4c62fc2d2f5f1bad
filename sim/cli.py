"""The ``ltv-mpc`` command line.

``ltv-mpc simulate NAME|FILE [--solver S] [--terminal T] [--out DIR] [--json FILE] [--no-plots]``
    Run a scenario in closed loop and write its outputs (see :mod:`sim.results`).
``ltv-mpc scenarios [--show NAME]``
    List the built-in scenarios, or print one as TOML.
``ltv-mpc terminal ...``, ``ltv-mpc bench ...``
    Terminal-set report and timing benchmark (other packages; imported on use).

A user error prints one line ``ltv-mpc: error: <message>`` on stderr and exits with code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from ltv_mpc.errors import LtvMpcError

PROG = "ltv-mpc"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=PROG, description="Event-triggered distributed MPC "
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


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``ltv-mpc``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("terminal", "bench"):
        return _delegate(argv[0], argv[1:])
    args = _parser().parse_args(argv)
    try:
        if args.command == "simulate":
            return _simulate(args)
        return _scenarios(args)
    except (LtvMpcError, FileNotFoundError) as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2


def _delegate(command: str, rest: list[str]) -> int:
    run: Callable[[list[str]], int]
    try:
        if command == "terminal":
            from terminal_sets.report import terminal_command

            run = terminal_command
        else:
            from benchmarks.bench import bench_command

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
