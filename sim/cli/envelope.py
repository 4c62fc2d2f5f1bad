"""``ltv-mpc envelope SCENARIO [--agent quadcopter0] [--directions 16] [--seeds 20]``.

The largest constant horizontal wind each configuration (agent x terminal mode) tolerates,
by direction (:mod:`sim.campaign.envelope`): writes ``envelope.json`` and the polar plot
``envelope.png`` in the output folder and prints the table.
"""

from __future__ import annotations

import argparse
import datetime
from pathlib import Path
from typing import Any

from sim.cli.argtypes import float_where, int_at_least, positive_float
from sim.cli.campaign_cmd import add_executor_args, executor_from, write_json


def _window(text: str) -> tuple[float, float]:
    start, sep, stop = text.partition(":")
    try:
        value = (float(start), float(stop))
    except ValueError:
        value = (-1.0, -1.0)
    if not sep or not 0 <= value[0] < value[1]:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected START:STOP seconds, "
                                         "0 <= START < STOP")
    return value


#: ``--landing-rate``: 1 (every seed lands) is allowed, 0 is not.
_fraction = float_where(lambda v: 0.0 < v <= 1.0, "a fraction in (0, 1]")


def add_envelope(sub: Any) -> None:
    """Register ``envelope``."""
    env = sub.add_parser("envelope", help="largest tolerated constant wind, by direction")
    env.add_argument("scenario", help="built-in or TOML file (its first [[wind]] gives the "
                     "window)")
    env.add_argument("--agent", action="append", default=[], metavar="AGENT",
                     help="agent the wind acts on: an index or <kind><index among its kind>, "
                     "e.g. quadcopter0, boat0 (repeatable; default the first of each kind)")
    env.add_argument("--terminal", default="ellipsoid,none",
                     help="comma-separated terminal modes (default ellipsoid,none)")
    env.add_argument("--directions", type=int_at_least(1), default=16,
                     help="horizontal directions (default 16)")
    env.add_argument("--seeds", type=int_at_least(1), default=20,
                     help="runs per magnitude (default 20)")
    env.add_argument("--max-magnitude", type=positive_float, default=16.0,
                     help="upper end of the bisection, m/s^2 (default 16)")
    env.add_argument("--tolerance", type=positive_float, default=0.25,
                     help="width of the final bracket, m/s^2 (default 0.25)")
    env.add_argument("--landing-rate", type=_fraction, default=0.95,
                     help="required landing rate over the seeds (default 0.95)")
    env.add_argument("--gust-std", type=float, default=1.0,
                     help="std of the seeded gust added per horizontal axis, m/s^2 (default 1)")
    env.add_argument("--window", type=_window, help="wind window START:STOP, s (default the "
                     "file's first [[wind]])")
    env.add_argument("--duration", type=positive_float,
                     help="simulated seconds per run (default the file's)")
    env.add_argument("--out", type=Path,
                     help="output folder (default runs/envelope-<name>-<time>/)")
    add_executor_args(env)
    env.add_argument("--json", dest="json_path", help="also write the result to FILE "
                     "('-' for stdout)")


def run_envelope_command(args: argparse.Namespace) -> int:
    """``ltv-mpc envelope``."""
    from sim.cli.output import check_json_path

    check_json_path(args.json_path, created=[args.out] if args.out is not None else [])
    from sim.analysis import format_table
    from sim.campaign.envelope import (
        EnvelopeConfig,
        check_search,
        envelope_table,
        plot_envelope,
        resolve_agent,
        run_envelope,
    )
    from sim.campaign.runs import tqdm_progress
    from sim.scenario import load_scenario

    # the search's flags, named as flags, before the scenario is loaded or anything runs
    check_search(args.max_magnitude, args.tolerance, args.gust_std, args.landing_rate,
                 name=lambda field: "--" + field.replace("_", "-"))
    scenario = load_scenario(args.scenario)
    if args.agent:
        agents = tuple(resolve_agent(scenario, a) for a in args.agent)
    else:
        kinds = [a.kind for a in scenario.agents]
        agents = tuple(kinds.index(k) for k in dict.fromkeys(kinds))
    config = EnvelopeConfig(agents=agents, terminals=tuple(t.strip() for t in
                                                           args.terminal.split(",")),
                            directions=args.directions, seeds=args.seeds,
                            max_magnitude=args.max_magnitude, tolerance=args.tolerance,
                            landing_rate=args.landing_rate, gust_std=args.gust_std,
                            window=args.window, duration=args.duration)
    from sim.campaign.envelope import wind_window

    wind_window(scenario, config)  # a missing window is an error before anything runs
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = args.out if args.out is not None else Path("runs") / f"envelope-{scenario.name}-{stamp}"
    out.mkdir(parents=True, exist_ok=True)
    bar, close = (tqdm_progress("envelope", 0) if not args.quiet
                  else (None, lambda: None))
    try:
        with executor_from(args) as executor:
            data = run_envelope(scenario, config, executor=executor,
                                progress=bar)
    finally:
        close()
    data["command"] = _command_line(args, scenario, config)
    write_json(data, str(out / "envelope.json"))
    plot_envelope(data, out / "envelope.png")
    write_json(data, args.json_path)
    if args.json_path != "-":
        print(format_table(envelope_table(data)))
        print(f"{data['runs']} runs; outputs in {out}")
    return 0



def _command_line(args: argparse.Namespace, scenario: Any, config: Any) -> str:
    """The command that reproduces ``config`` (every setting explicit)."""
    from sim.campaign.envelope import agent_label

    parts = ["ltv-mpc envelope", str(args.scenario)]
    parts += [f"--agent {agent_label(scenario, a)}" for a in config.agents]
    parts += [f"--terminal {','.join(config.terminals)}", f"--directions {config.directions}",
              f"--seeds {config.seeds}", f"--max-magnitude {config.max_magnitude:g}",
              f"--tolerance {config.tolerance:g}", f"--landing-rate {config.landing_rate:g}",
              f"--gust-std {config.gust_std:g}"]
    if config.window is not None:
        parts.append(f"--window {config.window[0]:g}:{config.window[1]:g}")
    if config.duration is not None:
        parts.append(f"--duration {config.duration:g}")
    return " ".join(parts)
