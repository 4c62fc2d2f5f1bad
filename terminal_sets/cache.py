"""Cache of computed terminal ingredients: an in-process dict and JSON files on disk.

Files live under ``$LTV_MPC_CACHE/terminal/`` (default ``~/.cache/ltv-mpc/terminal/``), one per
key. The key is a SHA-256 of everything the result depends on: the code version
:data:`CODE_VERSION`, the model kind and parameters (``dataclasses.asdict``), ``Q``, ``R``,
``kappa``, the variant, the seed and the number of starts. Loading parses JSON only (no
pickle) and treats an unreadable or malformed file as a miss; writing never raises.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.models.base import FloatArray, Model
from terminal_sets.ingredients import TerminalIngredients

CODE_VERSION = "terminal-sets-2"
ENV_VAR = "LTV_MPC_CACHE"

logger = logging.getLogger(__name__)
_memory: dict[str, TerminalIngredients] = {}


def cache_dir() -> Path:
    """Directory of the on-disk cache.

    ``$LTV_MPC_CACHE/terminal`` if the variable is set, else ``~/.cache/ltv-mpc/terminal``.
    """
    root = os.environ.get(ENV_VAR)
    base = Path(root) if root else Path.home() / ".cache" / "ltv-mpc"
    return base / "terminal"


def cache_key(model: Model, Q: FloatArray, R: FloatArray, *, kappa: float | None,
              kappa_fraction: float, variant: str, seed: int, n_starts: int) -> str:
    """SHA-256 (hex) of the inputs of :func:`terminal_sets.compute_terminal_ingredients`.

    The key is of the request (``kappa`` or, when it is ``None``, ``kappa_fraction``), so that a
    hit computes nothing: not even the LQR gain that the fraction refers to.
    """
    payload = {
        "version": CODE_VERSION,
        "kind": model.kind,
        "params": dataclasses.asdict(model),
        "Q": np.asarray(Q, dtype=float).tolist(),
        "R": np.asarray(R, dtype=float).tolist(),
        "kappa": None if kappa is None else float(kappa),
        "kappa_fraction": None if kappa is not None else float(kappa_fraction),
        "variant": variant,
        "seed": int(seed),
        "n_starts": int(n_starts),
    }
    text = json.dumps(payload, sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


def to_json_dict(value: TerminalIngredients) -> dict[str, Any]:
    """JSON-ready dict of ``value`` (matrices as nested lists)."""
    return {
        "kind": value.kind,
        "K": value.K.tolist(),
        "P": value.P.tolist(),
        "kappa": value.kappa,
        "kappa_bound": value.kappa_bound,
        "r1": value.r1,
        "alpha_bar": value.alpha_bar,
        "binding_constraint": value.binding_constraint,
        "margins": dict(value.margins),
    }


def from_json_dict(data: dict[str, Any]) -> TerminalIngredients:
    """Inverse of :func:`to_json_dict`; raises ``KeyError``/``TypeError``/``ValueError`` if bad."""
    K = np.array(data["K"], dtype=float)
    P = np.array(data["P"], dtype=float)
    if K.ndim != 2 or P.ndim != 2 or P.shape != (K.shape[1], K.shape[1]):
        raise ValueError(f"bad shapes K {K.shape}, P {P.shape}")
    return frozen_ingredients(
        kind=str(data["kind"]), K=K, P=P, kappa=float(data["kappa"]),
        kappa_bound=float(data["kappa_bound"]), r1=float(data["r1"]),
        alpha_bar=float(data["alpha_bar"]), binding_constraint=str(data["binding_constraint"]),
        margins={str(k): float(v) for k, v in dict(data["margins"]).items()})


def frozen_ingredients(*, K: FloatArray, P: FloatArray, **fields: Any) -> TerminalIngredients:
    """A :class:`TerminalIngredients` whose arrays are read-only copies (safe to share)."""
    K_ro, P_ro = np.array(K, dtype=float), np.array(P, dtype=float)
    K_ro.flags.writeable = False
    P_ro.flags.writeable = False
    return TerminalIngredients(K=K_ro, P=P_ro, **fields)


def load(key: str) -> TerminalIngredients | None:
    """Cached value of ``key`` (memory first, then disk), or ``None``."""
    if key in _memory:
        return _memory[key]
    path = cache_dir() / f"{key}.json"
    try:
        with path.open(encoding="utf-8") as stream:
            value = from_json_dict(json.load(stream))
    except FileNotFoundError:
        return None
    except (OSError, KeyError, TypeError, ValueError) as exc:
        logger.warning("ignoring unreadable terminal-set cache file %s: %s", path, exc)
        return None
    _memory[key] = value
    return value


def store(key: str, value: TerminalIngredients) -> bool:
    """Remember ``value`` in memory and on disk; ``False`` if the file could not be written."""
    _memory[key] = value
    directory = cache_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=f".{key}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as stream:
                json.dump(to_json_dict(value), stream, indent=1)
            os.replace(tmp, directory / f"{key}.json")
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    except OSError as exc:
        logger.warning("could not write terminal-set cache in %s: %s", directory, exc)
        return False
    return True


def clear_memory() -> None:
    """Forget the in-process cache (the files stay)."""
    _memory.clear()
