"""``ltv-mpc fly SCENARIO [--transport zenoh] [--realtime | --as-fast-as-possible] ...``.

One OS process per agent and one plant process over zenoh (:mod:`sim.transport`); the run
folder (``--out``, default ``runs/<name>-fly-<time>/``) gets ``summary.json``, the processes'
records and ``logs/``.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from sim.cli.argtypes import endpoint, positive_float
from sim.cli.common import add_json, add_out, add_quiet
from sim.cli.output import Output, check_json_path, distance, prepare_out_dir, seconds

#: What a fly run writes in its folder (emptied with --force).
FLY_FILES = ("summary.json", "scenario.toml", "logs")


def add_parser(sub: Any) -> None:
    """Register ``fly`` on the command line's subparsers."""
    fly = sub.add_parser("fly", help="agents as separate processes over zenoh")
    fly.add_argument("scenario", help="built-in name or TOML file")
    fly.add_argument("--transport", choices=("zenoh",), default="zenoh",
                     help="middleware (default zenoh)")
    clock = fly.add_mutually_exclusive_group()
    clock.add_argument("--realtime", dest="realtime", action="store_true",
                       help="every agent steps on the wall clock at 1/dt; the plant waits "
                       "for nobody")
    clock.add_argument("--as-fast-as-possible", dest="realtime", action="store_false",
                       help="lock-step on the plant's clock (default; same results as "
                       "simulate)")
    fly.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", type=endpoint,
                     help="a zenoh router, e.g. tcp/host:7447 (default: peers on 127.0.0.1)")
    fly.add_argument("--kill", action="append", default=[], metavar="AGENT@T",
                     help="SIGKILL agent AGENT at plant time T s (tests; repeatable)")
    fly.add_argument("--duration", type=positive_float,
                     help="simulated seconds (overrides the scenario)")
    fly.add_argument("--safe-height", type=positive_float, default=1.0,
                     help="height above the deck a lander holds when its platform is gone "
                     "(default 1 m)")
    fly.add_argument("--ready-timeout", type=positive_float, default=600.0,
                     help="seconds to wait for every process to warm up (default 600)")
    add_out(fly, "runs/<name>-fly-<time>/")
    add_json(fly, "the summary")
    add_quiet(fly)


def run(args: argparse.Namespace) -> int:
    """Run ``fly``; returns the exit code."""
    from sim.transport.launcher import Kill

    kills = [Kill.parse(k) for k in args.kill]  # before anything is written
    check_json_path(args.json_path, created=[args.out] if args.out is not None else [])
    if args.out is not None:
        prepare_out_dir(args.out, force=args.force, own_files=FLY_FILES if args.force else ())
    io = Output(args.json_path, quiet=args.quiet)
    with io.working():
        from sim.runner import default_out_dir
        from sim.scenario import load_scenario
        from sim.transport.launcher import fly

        scenario = load_scenario(args.scenario)
        if args.duration is not None:
            scenario = scenario.replace(duration=args.duration)
        out = args.out if args.out is not None else default_out_dir(f"{scenario.name}-fly")
        result = fly(scenario, out_dir=out, realtime=args.realtime, connect=args.connect,
                     kills=kills, safe_height=args.safe_height,
                     ready_timeout=args.ready_timeout,
                     on_progress=None if args.quiet else _to_stderr)
    s = result.summary
    io.write_json(s)
    rendezvous = (f"rendezvous at {seconds(s.get('rendezvous_time'), '?')}"
                  if s.get("rendezvous") else "no rendezvous")
    landing = (f"landed at {seconds(s.get('touchdown_time'), '?')}, "
               f"{distance(s.get('landing_offset_xy'), 'an unknown offset')} from the platform "
               "centre" if s.get("landed") else "did not land")
    io.say(f"{s['scenario']} ({s.get('clock')}): {rendezvous}; {landing}; "
           f"{s.get('messages_sent')} theta messages ({s.get('messages_on_wire')} on the wire); "
           f"outputs in {out}")
    for a in s.get("agents", []):
        lat = a["theta_latency_ms"]
        io.say(f"  {a['name']} ({a['kind']}): {a['outcome']}"
               f"{'' if a['reason'] is None else ' - ' + a['reason']}; step "
               f"{a['step_ms']['median']:.1f} / {a['step_ms']['max']:.1f} ms median / max, "
               f"deadline misses {a['deadline_misses']}, held inputs {a['held_inputs']}, "
               f"{_latency(lat)}")
    return 0 if s.get("complete") else 1


def _latency(lat: dict[str, Any]) -> str:
    """The theta messages' latency in words when there is none (no message arrived)."""
    values = [lat.get(k) for k in ("median", "p99", "max")]
    if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        return "no theta message received"
    median, p99, most = values
    return f"theta latency {median:.2f} / {p99:.2f} / {most:.2f} ms median / p99 / max"


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)
