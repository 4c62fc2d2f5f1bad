"""Exception hierarchy of ltv-mpc.

Every error raised on user input is an :class:`LtvMpcError`; subclasses also subclass the
matching builtin so that ``except ValueError`` keeps working.
"""

from __future__ import annotations

import math
import numbers


class LtvMpcError(Exception):
    """Base class of every error raised by ltv-mpc."""


class ConfigError(LtvMpcError, ValueError):
    """A parameter, option or scenario entry has a wrong value.

    The message names the field, the value received and what was expected.
    """


class DimensionError(ConfigError):
    """An array has the wrong shape."""


class SolverNotFound(LtvMpcError, ImportError):
    """The requested QP solver is unknown or its package is not installed."""


class SimulationError(LtvMpcError, RuntimeError):
    """The simulated plant left the domain of the model (non-finite state)."""


def renamed(message: str, names: dict[str, str]) -> str:
    """A :func:`bad_value` message with its field named as the user typed it (a command-line
    flag for a library field): ``renamed("n_points: got 0, ...", {"n_points": "--points"})``
    is ``"--points: got 0, ..."``; a message of another field is returned as it is."""
    field = message.split(":", 1)[0]
    return names[field] + message[len(field):] if field in names else message


def bad_value(field: str, value: object, expected: str) -> ConfigError:
    """Build the standard one-line error for a wrong value.

    Parameters
    ----------
    field
        Name of the field, as the user wrote it.
    value
        The value received.
    expected
        What was expected, in words.
    """
    return ConfigError(f"{field}: got {abbreviated(value)}, expected {expected}")


def abbreviated(value: object, limit: int = 60) -> str:
    """``repr(value)`` cut to at most ``limit`` characters (with an ellipsis when cut)."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return text[: limit - 3] + "..."


_FIELD_KINDS = {
    "positive": ("a positive finite number", lambda v: math.isfinite(v) and v > 0),
    "nonnegative": ("a non-negative finite number", lambda v: math.isfinite(v) and v >= 0),
}


def check_fields(obj: object, names: tuple[str, ...], kind: str, *, prefix: str = "") -> None:
    """Validate numeric fields of a (dataclass) object, raising the standard one-line error.

    Parameters
    ----------
    obj
        The object whose attributes are checked.
    names
        Attribute names.
    kind
        ``"positive"`` or ``"nonnegative"`` (finite floats), ``"count"`` (an integer >= 1) or
        ``"count0"`` (an integer >= 0); booleans are rejected everywhere.
    prefix
        Prepended to the field name in the message, e.g. ``"Quadcopter."``.

    Raises
    ------
    ConfigError
        Naming the first bad field, its value and what was expected.
    """
    for name in names:
        value = getattr(obj, name)
        if kind in ("count", "count0"):
            low = 1 if kind == "count" else 0
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise bad_value(f"{prefix}{name}", value, f"an integer >= {low}")
            continue
        expected, ok = _FIELD_KINDS[kind]
        try:
            good = (isinstance(value, numbers.Real) and not isinstance(value, bool)
                    and ok(float(value)))
        except (TypeError, ValueError, OverflowError):
            good = False
        if not good:
            raise bad_value(f"{prefix}{name}", value, expected)
