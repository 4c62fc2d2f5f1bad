"""Argument types shared by the command line and the benchmark: each returns the parsed
value or raises :class:`argparse.ArgumentTypeError` with a one-line message."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def int_at_least(low: int) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = low - 1
        if value < low:
            raise argparse.ArgumentTypeError(f"got {text!r}, expected an integer >= {low}")
        return value
    return parse


def float_where(ok: Callable[[float], bool], expected: str) -> Callable[[str], float]:
    """An argparse type: a float for which ``ok`` holds (text that is no number fails it)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not ok(value):
            raise argparse.ArgumentTypeError(f"got {text!r}, expected {expected}")
        return value
    return parse


positive_float = float_where(lambda v: math.isfinite(v) and v > 0, "a positive number")
probability = float_where(lambda v: 0.0 <= v < 1.0, "a probability in [0, 1)")


def probabilities(text: str) -> list[float]:
    try:
        return [probability(v) for v in text.split(",")]
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"got {text!r}, expected comma-separated "
                                         "probabilities in [0, 1)") from None


def endpoint(text: str) -> str:
    """A zenoh endpoint for ``--connect`` (:mod:`sim.transport.endpoints`)."""
    from sim.transport.endpoints import ENDPOINT_FORM, endpoint_problem

    problem = endpoint_problem(text)
    if problem is not None:
        raise argparse.ArgumentTypeError(f"got {text!r} ({problem}), expected {ENDPOINT_FORM}")
    return text
