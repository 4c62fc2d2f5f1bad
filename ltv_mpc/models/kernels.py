"""Compiled kernels of a vehicle, compiled once per machine and loaded from disk afterwards.

numba stores a compiled function on disk (``cache=True``) only when it is a module-level function
of a real file whose globals are plain values: a kernel that receives the model's equations as
an argument, or a closure built per model class, is compiled again by every process. So for each
vehicle class and each layer that needs kernels (:mod:`ltv_mpc.discretize`,
:mod:`ltv_mpc.qp.fused`), :func:`kernel_module` writes that layer's small kernel source, once,
as a Python file in the cache folder, runs it with the module-level names ``rhs`` and ``jac``
bound to the vehicle's equations (:attr:`Model.rhs_kernel`, :attr:`Model.jac_kernel`), and
returns the module. Its ``@njit(cache=True)`` kernels call the shared, inlined numba functions of
the layer (the one RK4, the QP readers), so the machine code numba writes beside the file holds
everything the kernel runs, and the next process loads it in milliseconds.

Cache folder
    ``$LTV_MPC_CACHE/kernels`` if that variable is set, else
    ``$XDG_CACHE_HOME/ltv-mpc/kernels``, else ``~/.cache/ltv-mpc/kernels``. Deleting it is
    always safe (the next process compiles again).
Invalidation
    The file name carries a key: the SHA-256 of the layer's kernel source, of the full source of
    the modules it depends on (the layer's module, the modules defining ``rhs`` and ``jac``), and
    of the Python and numba versions. Any change to the equations, the RK4 or the readers gives a
    new file, so stale machine code is never loaded; numba itself also checks the file's
    time stamp. Old files are left in place (several checkouts may share the folder).

The process that writes a new file logs ``compiling kernels for <label>, once`` at warning
level (stderr by default; never on stdout and not a Python warning).
"""

from __future__ import annotations

import hashlib
import importlib.util
import inspect
import logging
import marshal
import os
import re
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numba

if TYPE_CHECKING:  # the base class primes source_digest; only its type is needed here
    from ltv_mpc.models.base import Model

logger = logging.getLogger(__name__)

#: Environment variable that overrides the cache folder (its ``kernels`` sub-folder is used).
CACHE_ENV = "LTV_MPC_CACHE"
#: Bumped when the way modules are generated changes.
_FORMAT = "1"

_MODULES: dict[tuple[type[Model], str], ModuleType] = {}
_ANNOUNCED: set[type[Model]] = set()
_DIGESTS: dict[Any, str] = {}


def cache_dir() -> Path:
    """The folder of the generated kernel modules (module doc), not necessarily existing yet."""
    root = os.environ.get(CACHE_ENV)
    if root:
        return Path(root).expanduser() / "kernels"
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "ltv-mpc" / "kernels"


def kernel_module(cls: type[Model], layer: str, source: str,
                  depends: Sequence[ModuleType] = ()) -> ModuleType:
    """The compiled kernels of ``layer`` for the vehicle class ``cls``, loaded once per process.

    Parameters
    ----------
    cls
        The vehicle class; its ``rhs_kernel`` and ``jac_kernel`` become the generated module's
        globals ``rhs`` and ``jac`` (numba dispatchers).
    layer
        Short name of the layer, e.g. ``"discretize"``; one generated module per (class, layer).
    source
        Python source of the layer's kernels: module-level ``@njit(cache=True)`` functions that
        may call ``rhs`` and ``jac`` and the layer's own inlined numba functions.
    depends
        Modules whose numba functions the kernels call; their source enters the key.

    Returns
    -------
    ModuleType
        The generated module, registered in ``sys.modules``.
    """
    cached = _MODULES.get((cls, layer))
    if cached is not None:
        return cached
    stem = f"{layer}_{_identifier(cls.__qualname__)}_{_key(cls, source, depends)}"
    path, written = _write_once(stem, source, cls)
    if written and cls not in _ANNOUNCED:
        _ANNOUNCED.add(cls)
        logger.warning("compiling kernels for %s, once (cached in %s)", cls.label, path.parent)
    name = f"_ltv_mpc_kernels_{stem}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:  # pragma: no cover - a .py path always has one
        raise ImportError(f"cannot load the generated kernels {path}")
    module = importlib.util.module_from_spec(spec)
    module.rhs = cls.rhs_compiled  # type: ignore[attr-defined]
    module.jac = cls.jac_compiled  # type: ignore[attr-defined]
    # numba rebuilds a cached function's globals by importing its module by name
    sys.modules[name] = module
    spec.loader.exec_module(module)
    _MODULES[(cls, layer)] = module
    return module


def source_digest(obj: Any) -> str:
    """SHA-256 of the text that defines ``obj`` (a module, or a function: its whole module).

    Memoised per object at its first call, which should come when ``obj`` is defined (the
    modules of the kernels call it on import, :class:`Model` when a class is created), so that
    the key describes the code this process runs even if the file is edited later.
    """
    digest = _DIGESTS.get(obj)
    if digest is None:
        name = getattr(obj, "__qualname__", getattr(obj, "__name__", ""))
        text = f"{getattr(obj, '__module__', '')}:{name}\n".encode() + _source_of(obj)
        digest = _DIGESTS[obj] = hashlib.sha256(text).hexdigest()
    return digest


def _identifier(text: str) -> str:
    return re.sub(r"\W", "_", text)


def _source_of(obj: Any) -> bytes:
    """The text that defines ``obj``: its whole module's source where readable."""
    module = inspect.getmodule(obj)
    for target in (module, obj):
        if target is None:
            continue
        try:
            return inspect.getsource(target).encode()
        except (OSError, TypeError):
            continue
    code = getattr(obj, "__code__", None)
    return marshal.dumps(code) if code is not None else repr(obj).encode()


def _key(cls: type[Model], source: str, depends: Sequence[ModuleType]) -> str:
    digest = hashlib.sha256()
    for part in (_FORMAT, sys.version, numba.__version__, source):
        digest.update(part.encode())
        digest.update(b"\0")
    for obj in (*depends, cls.rhs_kernel, cls.jac_kernel):
        digest.update(source_digest(obj).encode())
    return digest.hexdigest()[:16]


def _write_once(stem: str, source: str, cls: type[Model]) -> tuple[Path, bool]:
    """The file ``<cache>/<stem>.py`` with ``source``, written atomically if absent.

    Returns the path and whether this process wrote it. A cache folder that cannot be written
    falls back to a private temporary folder (compiled again by every process, and logged).
    """
    text = (f'"""Kernels of {cls.__module__}.{cls.__qualname__}, generated by '
            f'ltv_mpc.models.kernels; do not edit.\n\n``rhs`` and ``jac`` are bound by the '
            f'loader before this module runs.\n"""\n\n{source.strip()}\n')
    folder = cache_dir()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        return _publish(folder / f"{stem}.py", text)
    except OSError as exc:
        fallback = Path(tempfile.mkdtemp(prefix="ltv-mpc-kernels-"))
        logger.warning("kernel cache %s is not writable (%s); compiling into %s for this "
                       "process only", folder, exc.strerror or exc, fallback)
        return _publish(fallback / f"{stem}.py", text)


def _publish(path: Path, text: str) -> tuple[Path, bool]:
    if path.exists():
        return path, False
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as handle:
            handle.write(text)
        try:
            os.link(tmp, path)  # atomic, and never replaces a file another process published
        except FileExistsError:
            return path, False
        except OSError:  # a file system without hard links
            os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path, True
