"""``ltv-mpc terminal``: the terminal ingredients of the paper's agents, checked and reported."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NoReturn

import numpy as np

from ltv_mpc.errors import ConfigError, renamed
from ltv_mpc.models import Boat, Model, Quadcopter, vehicle_class
from ltv_mpc.models.base import FloatArray
from terminal_sets.cache import to_json_dict
from terminal_sets.compute import compute_terminal_ingredients
from terminal_sets.ellipsoid import inner_polytope, inscribed_box_volume_ratio, lemma2_alpha
from terminal_sets.ingredients import TerminalIngredients
from terminal_sets.verify import SimulationReport, simulate_terminal_set

PROG = "ltv-mpc terminal"
#: ``alpha_bar`` reported in the paper's section 5.
PAPER_ALPHA_BAR: dict[type[Model], float] = {Quadcopter: 0.2064, Boat: 0.7129}
#: The paper's weights ``(Q, R)`` of its two agents (section 5).
PAPER_WEIGHTS: dict[type[Model], tuple[tuple[float, ...], tuple[float, ...]]] = {
    Quadcopter: ((30.0, 30.0, 6.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0, 1.0)),
    Boat: ((5.0, 5.0, 1.0, 1.0, 1.0, 1.0), (1.0, 1.0, 1.0)),
}
#: The paper's agents, by kind.
PAPER_KINDS = tuple(cls.kind for cls in PAPER_WEIGHTS)
#: Update of the rendezvous point used for the Lemma 2 growth, m (``eta = 0.1`` times a unit
#: direction).
THETA_STEP = 0.1


def paper_model(kind: str) -> Model:
    """The default model of ``kind``, one of :data:`PAPER_KINDS`."""
    return vehicle_class(kind)()


def paper_weights(kind: str) -> tuple[FloatArray, FloatArray]:
    """The paper's ``(Q, R)``: ``diag(30,30,6,1,...,1), I4`` and ``diag(5,5,1,1,1,1), I3``."""
    Q, R = PAPER_WEIGHTS[vehicle_class(kind)]
    return np.diag(Q), np.diag(R)


@dataclass(frozen=True, kw_only=True)
class AgentReport:
    """Everything ``ltv-mpc terminal`` prints for one agent.

    Attributes
    ----------
    model
        The model.
    ingredients
        Its terminal ingredients for the paper's weights.
    check
        Closed-loop simulation check at ``alpha_bar``.
    volume_ratio
        Volume of the inner polytope over that of the ellipsoid.
    box_volume_ratio
        Upper bound of the ratio of any box inscribed in the ellipsoid.
    lemma2_growth
        Growth ``||H_x 0.1 e||_P`` of alpha after one theta update of 0.1 m along x and y.
    """

    model: Model
    ingredients: TerminalIngredients
    check: SimulationReport
    volume_ratio: float
    box_volume_ratio: float
    lemma2_growth: dict[str, float]


def agent_report(kind: str, *, kappa: float | None, kappa_fraction: float,
                 n_points: int) -> AgentReport:
    """Compute and check the ingredients of one agent with the paper's weights."""
    model = paper_model(kind)
    Q, R = paper_weights(kind)
    ing = compute_terminal_ingredients(model, Q, R, kappa=kappa, kappa_fraction=kappa_fraction)
    check = simulate_terminal_set(model, ing, n_points=n_points)
    growth = {axis: lemma2_alpha(0.0, model.H_x, ing.P, THETA_STEP * np.eye(3)[i])
              for i, axis in enumerate("xy")}
    return AgentReport(model=model, ingredients=ing, check=check,
                       volume_ratio=inner_polytope(ing.P).volume_ratio,
                       box_volume_ratio=inscribed_box_volume_ratio(model.nx),
                       lemma2_growth=growth)


def format_report(rep: AgentReport) -> str:
    """Human-readable block of one agent."""
    ing, model = rep.ingredients, rep.model
    paper = PAPER_ALPHA_BAR[vehicle_class(ing.kind)]
    radii = ", ".join(f"{k.split(':', 1)[1]} {v:.4g}" for k, v in ing.margins.items()
                      if k.startswith("radius:"))
    K_clean = np.where(np.abs(ing.K) < 5e-5, 0.0, ing.K)
    K_rows = "\n".join("    " + " ".join(f"{v:8.4f}" for v in row) for row in K_clean)
    margins = ", ".join(f"{k} {v:.3g}" for k, v in rep.check.worst_margins.items())
    growth = rep.lemma2_growth
    lines = [
        f"{ing.kind}: x = [{', '.join(model.state_names)}], u = [{', '.join(model.input_names)}]",
        "  K (u = u_bar + K (x - x_bar)):", K_rows,
        "  eig(P): " + " ".join(f"{v:.4g}" for v in np.linalg.eigvalsh(ing.P)),
        f"  kappa = {ing.kappa:.4g} 1/s (bound {ing.kappa_bound:.4g}, "
        f"fraction {ing.kappa / ing.kappa_bound:.3g})",
        f"  r1 = {ing.r1:.4f}; radius per constraint: {radii}",
        f"  alpha_bar = {ing.alpha_bar:.4f} (paper {paper:.4f}), "
        f"binding: {ing.binding_constraint}",
        f"  decrease max on the set: {ing.margins['decrease_max']:.4g} (must be <= 0)",
        f"  simulation check: {rep.check.n_points} points, {rep.check.n_steps * rep.check.dt:.3g}"
        f" s, {rep.check.n_violations} violations; worst margins: {margins}",
        f"  inner polytope volume ratio {rep.volume_ratio:.4g} "
        f"(any inscribed box <= {rep.box_volume_ratio:.4g})",
        f"  Lemma 2: one theta update of {THETA_STEP} m grows alpha by ||H_x {THETA_STEP} e||_P"
        f" = {growth['x']:.4f} (x), {growth['y']:.4f} (y), "
        f"{max(growth.values()) / ing.alpha_bar:.2f} x alpha_bar",
    ]
    return "\n".join(lines)


def report_json(rep: AgentReport) -> dict[str, Any]:
    """JSON entry of one agent (the keys of :func:`terminal_sets.cache.to_json_dict` and more)."""
    data = to_json_dict(rep.ingredients)
    data["margins"].update({f"simulation:{k}": v for k, v in rep.check.worst_margins.items()})
    data["paper_alpha_bar"] = PAPER_ALPHA_BAR[vehicle_class(rep.ingredients.kind)]
    data["simulation_violations"] = rep.check.n_violations
    data["volume_ratio"] = rep.volume_ratio
    data["lemma2_growth"] = rep.lemma2_growth
    return data


class _UsageError(Exception):
    """Raised by the parser instead of exiting."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _UsageError(message)


def _number(low: float, high: float, expected: str) -> Callable[[str], float]:
    """An argparse type: a finite number in ``[low, high)``."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"got {text!r}, expected {expected}") from None
        if not (math.isfinite(value) and low <= value < high):
            raise argparse.ArgumentTypeError(f"got {text}, expected {expected}")
        return value

    return parse


def _points(text: str) -> int:
    """An argparse type: the number of initial states, an integer >= 2."""
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 2 or str(value) != text.strip():
        raise argparse.ArgumentTypeError(f"got {text!r}, expected an integer >= 2")
    return value


def build_parser() -> argparse.ArgumentParser:
    """Parser of ``ltv-mpc terminal``."""
    parser = _Parser(prog=PROG, description="Terminal ingredients (K, P, kappa, r1, alpha_bar) "
                     "of the paper's agents, with the paper's weights, checked by simulation.")
    parser.add_argument("--agent", choices=PAPER_KINDS,
                        help="only this agent (default: both)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--kappa",
                       type=_number(0.0, math.inf, "a value in [0, kappa bound) (1/s)"),
                       help="decay rate, 1/s, in [0, kappa bound)")
    group.add_argument("--kappa-fraction", type=_number(0.0, 1.0, "a value in [0, 1)"),
                       default=0.9, help="fraction of the kappa bound, in [0, 1) (default 0.9)")
    parser.add_argument("--points", type=_points, default=2000,
                        help="initial states of the simulation check (default 2000)")
    parser.add_argument("--quiet", "-q", action="store_true",
                        help="no progress lines on standard error")
    parser.add_argument("--json", metavar="FILE", help="also write the results as JSON to FILE "
                        "('-': to standard output, which then carries nothing else; the "
                        "report goes to standard error)")
    return parser


def _json_target_error(value: str) -> str | None:
    """Why ``--json value`` cannot be written (checked before any work), or ``None``."""
    if value == "-":
        return None
    parent = os.path.dirname(value) or "."
    if os.path.isdir(value):
        return f"--json: got {value!r}, which is a directory; expected a file name"
    if not os.path.isdir(parent):
        return f"--json: got {value!r}, but the directory {parent!r} does not exist"
    if not os.access(value if os.path.exists(value) else parent, os.W_OK):
        return f"--json: got {value!r}, which is not writable"
    return None


def terminal_command(argv: list[str] | None = None) -> int:
    """Run ``ltv-mpc terminal``; return the exit code (0 ok, 2 on a user error).

    Parameters
    ----------
    argv
        Arguments after ``terminal``; ``None`` reads ``sys.argv[1:]``.
    """
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        print(f"ltv-mpc: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return exc.code if isinstance(exc.code, int) else 0
    problem = None if args.json is None else _json_target_error(args.json)
    if problem is not None:
        print(f"ltv-mpc: error: {problem}", file=sys.stderr)
        return 2
    kinds = [args.agent] if args.agent else list(PAPER_KINDS)
    reports: list[AgentReport] = []
    for n, kind in enumerate(kinds, start=1):
        if not args.quiet:  # progress: a cache miss computes for seconds (the check simulates)
            print(f"{PROG}: {kind} ({n}/{len(kinds)}): terminal ingredients and their "
                  f"check on {args.points} initial states", file=sys.stderr, flush=True)
        try:
            reports.append(agent_report(kind, kappa=args.kappa,
                                        kappa_fraction=args.kappa_fraction,
                                        n_points=args.points))
        except ConfigError as exc:  # the kappa bound is the model's: known only here
            message = renamed(str(exc), {"kappa_fraction": "--kappa-fraction",
                                         "kappa": "--kappa", "n_points": "--points"})
            print(f"ltv-mpc: error: {kind}: {message}", file=sys.stderr)
            return 2
    to_stdout = args.json == "-"
    print("\n\n".join(format_report(rep) for rep in reports),
          file=sys.stderr if to_stdout else sys.stdout)
    if to_stdout:
        json.dump({"agents": [report_json(rep) for rep in reports]}, sys.stdout, indent=2)
        sys.stdout.write("\n")
    elif args.json:
        try:
            with open(args.json, "w", encoding="utf-8") as stream:
                json.dump({"agents": [report_json(rep) for rep in reports]}, stream, indent=2)
        except OSError as exc:
            print(f"ltv-mpc: error: --json: cannot write {args.json!r}: {exc.strerror}",
                  file=sys.stderr)
            return 2
    return 0
