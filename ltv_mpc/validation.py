"""Checks of user input shared by every layer (layer 0: imports only numpy and the errors).

Each function takes the field's name as the user wrote it, so that the error it raises names
the field, the value received (abbreviated) and what was expected. None of them coerces a
string, a boolean or a complex number into a float: those are errors, not silent conversions.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ltv_mpc.errors import DimensionError, bad_value

FloatArray = NDArray[np.float64]

#: Largest accepted eigenvalue of a weight, and the smallest (the ratio bounds its conditioning).
WEIGHT_MAX = 1e10
WEIGHT_MIN = 1e-10

#: Largest number of horizon steps ``T / dt`` (a QP of this size is already minutes per step).
MAX_HORIZON_STEPS = 10_000


def _is_real_scalar(value: object) -> bool:
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return value.dtype.kind in "iuf"
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def real_array(name: str, value: ArrayLike) -> FloatArray:
    """``value`` as a float array, refusing strings, ragged nesting, booleans and complex numbers.

    Raises
    ------
    ConfigError
        Naming ``name`` and what was received.
    """
    if isinstance(value, str | bytes):
        raise bad_value(name, value, "numbers, not a string")
    try:
        arr = np.asarray(value)
    except (TypeError, ValueError):
        raise bad_value(name, value, "a rectangular array of numbers") from None
    if arr.dtype.kind == "c":
        raise bad_value(name, value, "real numbers (got complex values)")
    if arr.dtype.kind not in "iuf":
        raise bad_value(name, value, "a rectangular array of real numbers")
    return arr.astype(float, copy=False)


def positive(name: str, value: Any, *, maximum: float = math.inf) -> float:
    """A positive finite real number (``bool`` and ``str`` refused), at most ``maximum``.

    Raises
    ------
    ConfigError
        If ``value`` is not a real number, or not in ``(0, maximum]``.
    """
    expected = ("a positive finite number" if maximum == math.inf
                else f"a positive number at most {maximum:g}")
    if not _is_real_scalar(value):
        raise bad_value(name, value, expected)
    v = float(value)
    if not (math.isfinite(v) and 0.0 < v <= maximum):
        raise bad_value(name, value, expected)
    return v


def vector(name: str, value: ArrayLike, size: int) -> FloatArray:
    """A finite real vector of shape ``(size,)``.

    Raises
    ------
    DimensionError
        If the shape is wrong.
    ConfigError
        If an entry is not a finite real number.
    """
    return matrix(name, value, (size,))


def matrix(name: str, value: ArrayLike, shape: Sequence[int]) -> FloatArray:
    """A finite real matrix of the given shape.

    Raises
    ------
    DimensionError
        If the shape is wrong.
    ConfigError
        If an entry is not a finite real number.
    """
    arr = real_array(name, value)
    if arr.shape != tuple(shape):
        raise DimensionError(f"{name}: got shape {arr.shape}, expected {tuple(shape)}")
    if not np.all(np.isfinite(arr)):
        raise bad_value(name, "non-finite entries", "finite entries")
    return arr


def weight_matrix(name: str, value: ArrayLike, size: int) -> FloatArray:
    """A weight from a diagonal (length ``size``) or a full matrix, checked positive definite.

    The eigenvalues must lie in ``[WEIGHT_MIN, WEIGHT_MAX]``: beyond that the Riccati and
    Lyapunov solves of the terminal ingredients, and the QP solvers, lose every digit.

    Returns
    -------
    ndarray
        The symmetric weight, shape (size, size) (``(M + M^T) / 2``, ``M`` itself when exactly
        symmetric).

    Raises
    ------
    DimensionError
        If the shape is neither (size,) nor (size, size).
    ConfigError
        If an entry is not a finite real number, or the matrix is not symmetric, not positive
        definite, or has an eigenvalue outside the accepted range.
    """
    arr = real_array(name, value)
    if arr.shape == (size,):
        arr = np.diag(arr)
    if arr.shape != (size, size):
        raise DimensionError(
            f"{name}: got shape {arr.shape}, expected ({size},) or ({size}, {size})")
    if not np.all(np.isfinite(arr)):
        raise bad_value(name, "non-finite entries", "finite entries")
    scale = float(np.max(np.abs(arr)))
    if scale > WEIGHT_MAX:
        raise bad_value(name, f"an entry of {scale:.3g}",
                        f"a weight with eigenvalues in [{WEIGHT_MIN:g}, {WEIGHT_MAX:g}]")
    asym = float(np.max(np.abs(arr - arr.T)))
    if asym > 1e-10 * max(1.0, scale):
        raise bad_value(name, f"a non-symmetric matrix (max |M - M^T| = {asym:.3g})",
                        "a symmetric matrix")
    arr = 0.5 * (arr + arr.T)
    eig = np.linalg.eigvalsh(arr)
    if eig[0] <= 0:
        raise bad_value(name, f"smallest eigenvalue {eig[0]:.6g}", "a positive-definite weight")
    if eig[0] < WEIGHT_MIN or eig[-1] > WEIGHT_MAX:
        raise bad_value(name, f"eigenvalues in [{eig[0]:.3g}, {eig[-1]:.3g}]",
                        f"eigenvalues in [{WEIGHT_MIN:g}, {WEIGHT_MAX:g}]")
    return arr


def horizon_steps(horizon: Any, dt: Any) -> int:
    """Number of steps ``N = horizon / dt``, checked to be a whole number in ``[1, MAX]``.

    Raises
    ------
    ConfigError
        If ``dt`` or ``horizon`` is not a positive real number, or ``horizon`` is not a
        multiple of ``dt``, or gives more than :data:`MAX_HORIZON_STEPS` steps.
    """
    dt_value = positive("dt", dt)
    horizon_value = positive("horizon", horizon)
    steps = horizon_value / dt_value
    if not math.isfinite(steps) or steps > MAX_HORIZON_STEPS:
        raise bad_value("horizon", horizon,
                        f"at most {MAX_HORIZON_STEPS} steps of dt = {dt_value:g}")
    if round(steps) < 1 or abs(steps - round(steps)) > 1e-9 * max(1.0, steps):
        raise bad_value("horizon", horizon, f"a positive multiple of dt = {dt_value}")
    return round(steps)


def settings_mapping(name: str, value: Any) -> dict[str, Any]:
    """A mapping of setting names (strings) to values, copied into a dict; ``None`` is empty.

    Raises
    ------
    ConfigError
        If ``value`` is not a mapping or a key is not a string.
    """
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise bad_value(name, value, "a mapping of setting names to values")
    for key in value:
        if not isinstance(key, str):
            raise bad_value(name, key, "setting names as strings")
    return dict(value)


__all__ = ["MAX_HORIZON_STEPS", "WEIGHT_MAX", "WEIGHT_MIN", "horizon_steps",
           "matrix", "positive", "real_array", "settings_mapping", "vector", "weight_matrix"]
