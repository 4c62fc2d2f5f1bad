"""Exception hierarchy of ltv-mpc.

Every error raised on user input is an :class:`LtvMpcError`; subclasses also subclass the
matching builtin so that ``except ValueError`` keeps working.
"""

from __future__ import annotations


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
    return ConfigError(f"{field}: got {value!r}, expected {expected}")
