"""Vehicle registry: built-in names and ``"package.module:ClassName"`` plug-ins.

A scenario names its vehicles by ``kind``. A registered name (the built-ins ``"quadcopter"``
and ``"boat"``, or any class passed to :func:`register_vehicle`) is looked up in
:data:`VEHICLES`; any other ``kind`` must read ``"package.module:ClassName"`` and is imported,
first from the given search folders (a scenario file's folder), then from :data:`sys.path`.
Either way the result is a subclass of :class:`ltv_mpc.models.base.Model`; the simulator reads
everything else (role, label, disturbance channels, heading, solver settings) from the class.

Errors are one-line :class:`ltv_mpc.errors.ConfigError` naming the field that held the kind
(``agent[1].kind: got 'car', expected ...``).
"""

from __future__ import annotations

import importlib
import importlib.machinery
import inspect
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from types import MappingProxyType

from ltv_mpc.errors import ConfigError
from ltv_mpc.models.base import Model
from ltv_mpc.models.boat import Boat
from ltv_mpc.models.quadcopter import Quadcopter

_REGISTRY: dict[str, type[Model]] = {"quadcopter": Quadcopter, "boat": Boat}

#: Registered vehicles by name (read-only view; add with :func:`register_vehicle`).
VEHICLES: Mapping[str, type[Model]] = MappingProxyType(_REGISTRY)

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_-]*")
_DOTTED = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
_SHOWN = 40  # characters of a bad kind quoted in a message


def _shown(value: object) -> str:
    text = repr(value)
    return text if len(text) <= _SHOWN else text[:_SHOWN - 3] + "..."


def _check_model_class(field: str, kind: str, obj: object) -> type[Model]:
    if not (isinstance(obj, type) and issubclass(obj, Model)) or obj is Model:
        raise ConfigError(f"{field}: got {_shown(kind)}, expected a subclass of "
                          f"ltv_mpc.models.Model (it names a {type(obj).__name__}: "
                          f"{_shown(obj)})")
    if inspect.isabstract(obj):
        missing = ", ".join(sorted(getattr(obj, "__abstractmethods__", ())))
        raise ConfigError(f"{field}: got {_shown(kind)}, expected a vehicle class that "
                          f"implements every member (abstract: {missing})")
    return obj


def register_vehicle(cls: type[Model], *, name: str | None = None) -> type[Model]:
    """Register a vehicle class under ``name`` (default its ``kind``); usable as a decorator.

    Parameters
    ----------
    cls
        A subclass of :class:`ltv_mpc.models.base.Model`.
    name
        The name scenarios use in ``kind``: letters, digits, ``_`` and ``-``.

    Returns
    -------
    type
        ``cls`` itself.

    Raises
    ------
    ConfigError
        If ``cls`` is not a vehicle class, the name is not plain, or the name is taken by
        another class (the built-ins can never be replaced).
    """
    cls = _check_model_class("register_vehicle", getattr(cls, "__name__", repr(cls)), cls)
    key = name if name is not None else getattr(cls, "kind", None)
    if not isinstance(key, str) or not _NAME.fullmatch(key):
        raise ConfigError(f"register_vehicle.name: got {_shown(key)}, expected a plain name "
                          "(letters, digits, _ and -)")
    current = _REGISTRY.get(key)
    if current is not None and current is not cls:
        raise ConfigError(f"register_vehicle.name: got {key!r}, already registered for "
                          f"{current.__module__}.{current.__qualname__}")
    _REGISTRY[key] = cls
    return cls


@contextmanager
def _searched_first(folders: Sequence[Path]) -> Iterator[None]:
    """Put ``folders`` in front of :data:`sys.path` for the duration of an import."""
    added = [str(f) for f in folders if str(f) not in sys.path]
    sys.path[:0] = added
    try:
        yield
    finally:
        for entry in added:
            if entry in sys.path:
                sys.path.remove(entry)


def _import(field: str, kind: str, module_name: str, folders: Sequence[Path]) -> object:
    top = module_name.split(".")[0]
    importlib.invalidate_caches()
    local = next((spec for f in folders
                  if (spec := importlib.machinery.PathFinder.find_spec(top, [str(f)]))), None)
    cached = sys.modules.get(top)
    if (local is not None and cached is not None
            and getattr(cached, "__file__", None) != local.origin):
        raise ConfigError(f"{field}: got {_shown(kind)}: a module {top!r} is already imported "
                          f"from {getattr(cached, '__file__', '?')}, not {local.origin}; "
                          "rename one of them")
    with _searched_first(folders):
        try:
            return importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            where = ", ".join(str(f) for f in folders)
            raise ConfigError(f"{field}: got {_shown(kind)}: no module named {exc.name!r} "
                              f"(searched {where + ' and ' if where else ''}sys.path)") from None
        except Exception as exc:  # noqa: BLE001 - any error of the user's module, in one line
            first = str(exc).splitlines()[0][:80] if str(exc) else ""
            raise ConfigError(f"{field}: got {_shown(kind)}: importing {module_name} failed: "
                              f"{type(exc).__name__}: {first}") from None


def vehicle_class(kind: object, search_dirs: Sequence[str | Path] = (), *,
                  field: str = "kind") -> type[Model]:
    """The vehicle class that ``kind`` names.

    Parameters
    ----------
    kind
        A registered name (:data:`VEHICLES`) or ``"package.module:ClassName"``.
    search_dirs
        Folders searched for the module before :data:`sys.path` (a scenario file's folder).
    field
        The field name used in error messages, e.g. ``"agent[1].kind"``.

    Returns
    -------
    type
        A subclass of :class:`ltv_mpc.models.base.Model`.

    Raises
    ------
    ConfigError
        If ``kind`` is not a string, names no registered vehicle and no importable class, or
        names something that is not a vehicle class.
    """
    expected = (f"one of {', '.join(sorted(_REGISTRY))} or 'package.module:ClassName'")
    if not isinstance(kind, str):
        raise ConfigError(f"{field}: got {_shown(kind)}, expected {expected}")
    if kind in _REGISTRY:
        return _REGISTRY[kind]
    module_name, colon, qualname = kind.partition(":")
    if not colon or not _DOTTED.fullmatch(module_name) or not _DOTTED.fullmatch(qualname):
        raise ConfigError(f"{field}: got {_shown(kind)}, expected {expected}")
    module = _import(field, kind, module_name, [Path(d) for d in search_dirs])
    obj: object = module
    for part in qualname.split("."):
        if not hasattr(obj, part):
            raise ConfigError(f"{field}: got {_shown(kind)}: module {module_name} has no "
                              f"attribute {qualname!r}")
        obj = getattr(obj, part)
    return _check_model_class(field, kind, obj)
