"""``ltv-mpc scenarios``: the built-in scenarios, each with a one-line description."""

from __future__ import annotations

import argparse
import sys
import tomllib
from importlib import resources
from typing import Any

from sim.cli.common import add_json, add_quiet
from sim.cli.output import Output, check_json_path


def add_parser(sub: Any) -> None:
    """Register ``scenarios``."""
    p = sub.add_parser("scenarios", help="list the built-in scenarios",
                       description="List the built-in scenarios with a one-line description, "
                       "or print one as TOML.")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--show", metavar="NAME", help="print a scenario (built-in name or "
                       "file) as TOML")
    add_json(group, "the list (name and description of each built-in)")
    add_quiet(p)


def description(text: str) -> str:
    """A scenario file's one-line description: its ``description`` key if it has one, else
    its first leading comment line, else ``""``."""
    try:
        value = tomllib.loads(text).get("description")
    except tomllib.TOMLDecodeError:
        value = None
    if isinstance(value, str) and value.strip():
        return " ".join(value.split())
    for line in text.splitlines():
        stripped = line.strip()
        if not stripped:
            continue
        if not stripped.startswith("#"):
            break
        comment = stripped.lstrip("#").strip()
        if comment:
            return comment
    return ""


def builtin_descriptions() -> list[dict[str, str]]:
    """``[{"name": ..., "description": ...}]`` for every built-in, by name."""
    folder = resources.files("sim") / "scenarios"
    files = sorted((p for p in folder.iterdir() if p.name.endswith(".toml")),
                   key=lambda p: p.name[:-5])
    return [{"name": p.name[:-5], "description": description(p.read_text(encoding="utf-8"))}
            for p in files]


def run(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code."""
    check_json_path(args.json_path)
    io = Output(args.json_path, quiet=args.quiet)
    if args.show:
        from sim.scenario import dumps, load_scenario

        sys.stdout.write(dumps(load_scenario(args.show)))
        return 0
    entries = builtin_descriptions()
    io.write_json({"scenarios": entries})
    width = max((len(e["name"]) for e in entries), default=0)
    for e in entries:
        io.say(f"{e['name']:<{width}}  {e['description']}".rstrip())
    return 0
