"""Conventions shared by every subcommand: where output goes, and how it reads.

* ``--json -`` puts JSON, and nothing else, on standard output: while the command works, file
  descriptor 1 points at standard error (so a solver's banner printed from C lands there), and
  every human line goes to standard error.
* Output locations are checked before any work (:func:`check_json_path`,
  :func:`prepare_out_dir`); a bad one is a :class:`OutputError` (one line, exit code 2).
* Progress goes to standard error (:class:`Progress`): a tqdm bar on a terminal, otherwise a
  line per unit of work or every few seconds; ``--quiet`` silences it.
* Numbers for people are rounded to what they mean (:func:`seconds`, :func:`distance`,
  :func:`milliseconds`); missing values are words. JSON keeps full precision.

Nothing here imports the simulator, so checking the options costs no start-up time.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, TextIO


class OutputError(ValueError):
    """An output location that cannot be used (one line, exit code 2).

    Not an :class:`ltv_mpc.errors.LtvMpcError`, so that checking the options does not import
    the library (which compiles and takes seconds on a cold start).
    """


# -- output locations --------------------------------------------------------------------------

def _shown(path: Path | str) -> str:
    text = str(path)
    return repr(text if len(text) <= 60 else text[:57] + "...")


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists() or candidate.is_symlink():
            return candidate
    return Path(".")


def _check_creatable_dir(option: str, path: Path) -> None:
    """``path`` is a directory, or can be created as one (no file on the way, writable)."""
    base = _nearest_existing(path)
    if not base.is_dir():
        what = "is a file" if base == path else f"is under the file {_shown(base)}"
        raise OutputError(f"{option}: got {_shown(path)}, which {what}; expected a directory")
    if base != path and not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(f"{option}: got {_shown(path)}, cannot create it: "
                          f"{_shown(base)} is not writable")
    if base == path and not os.access(path, os.W_OK | os.X_OK):
        raise OutputError(f"{option}: got {_shown(path)}, a directory that is not writable")


def check_json_path(value: str | None, *, created: Iterable[Path] = ()) -> None:
    """Check a ``--json`` target before any work.

    ``None`` and ``"-"`` (standard output) always pass. A file must be in an existing, writable
    directory (or in one of ``created``, the directories the command itself will create), and
    must not be a directory itself.

    Raises
    ------
    OutputError
        If the file cannot be written there.
    """
    if value is None or value == "-":
        return
    path = Path(value)
    if value.endswith(("/", os.sep)) or path.is_dir():
        raise OutputError(f"--json: got {_shown(value)}, which is a directory; expected a file "
                          "name (or '-' for standard output)")
    parent = path.parent
    if any(_same(parent, c) for c in created):
        return
    if not parent.exists():
        raise OutputError(f"--json: got {_shown(value)}, but the directory {_shown(parent)} "
                          "does not exist")
    if not parent.is_dir():
        raise OutputError(f"--json: got {_shown(value)}, but {_shown(parent)} is not a directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise OutputError(f"--json: got {_shown(value)}, a file that is not writable")
    if not path.exists() and not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"--json: got {_shown(value)}, but the directory {_shown(parent)} "
                          "is not writable")


def _same(a: Path, b: Path) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


def prepare_out_dir(path: Path, *, force: bool, own_files: Iterable[str],
                    own_globs: Iterable[str] = ()) -> None:
    """Check an ``--out`` directory before any work; with ``force``, remove our old files.

    A missing directory passes (the command creates it); an existing empty one passes; an
    existing non-empty one is refused unless ``force``, which deletes the files this tool
    writes there (``own_files``, names relative to ``path``, and matches of ``own_globs``) and
    leaves anything else in place.

    Raises
    ------
    OutputError
        If ``path`` is a file, lies under a file, cannot be created or written, or is a
        non-empty directory and ``force`` is false.
    """
    _check_creatable_dir("--out", path)
    if not path.is_dir() or not any(path.iterdir()):
        return
    if not force:
        raise OutputError(f"--out: {_shown(path)} exists and is not empty; choose a new "
                          "directory or pass --force to replace this tool's files in it")
    doomed = [path / name for name in own_files]
    for pattern in own_globs:
        doomed.extend(path.glob(pattern))
    for file in doomed:
        if file.is_file() or file.is_symlink():
            file.unlink()
    for sub in sorted({f.parent for f in doomed if f.parent != path}, reverse=True):
        with contextlib.suppress(OSError):  # not empty: it holds someone else's files
            sub.rmdir()


# -- standard output ---------------------------------------------------------------------------

class Output:
    """Where the lines of one command go.

    Parameters
    ----------
    json_path
        The ``--json`` value: ``"-"`` sends JSON to standard output and every human line to
        standard error.
    quiet
        Silence progress.
    """

    def __init__(self, json_path: str | None = None, *, quiet: bool = False) -> None:
        self.json_path = json_path
        self.json_to_stdout = json_path == "-"
        self.quiet = quiet

    @property
    def human(self) -> TextIO:
        """The stream for human-readable results."""
        return sys.stderr if self.json_to_stdout else sys.stdout

    def say(self, line: str) -> None:
        """Print a human-readable line (standard error when standard output carries JSON)."""
        print(line, file=self.human, flush=True)

    def error(self, line: str) -> None:
        """Print ``ltv-mpc: <line>`` on standard error."""
        print(f"ltv-mpc: {line}", file=sys.stderr, flush=True)

    def warn(self, line: str) -> None:
        """Print a warning line on standard error."""
        print(f"warning: {line}", file=sys.stderr, flush=True)

    def write_json(self, doc: Any) -> None:
        """Write ``doc`` to the ``--json`` target (full precision; NaN as null)."""
        from sim.results import dumps_json, write_text_atomic

        if self.json_path is None:
            return
        text = dumps_json(doc, indent=2) + "\n"
        if self.json_to_stdout:
            sys.stdout.write(text)
            sys.stdout.flush()
        else:
            write_text_atomic(Path(self.json_path), text)

    @contextlib.contextmanager
    def working(self) -> Iterator[None]:
        """While the command works: if standard output carries JSON, point both
        ``sys.stdout`` and file descriptor 1 at standard error (what C libraries print, such
        as HiGHS's banner, goes there too), and restore them afterwards."""
        if not self.json_to_stdout:
            yield
            return
        sys.stdout.flush()
        sys.stderr.flush()
        try:
            saved_fd = os.dup(1)
        except OSError:  # no descriptor 1 (embedded use): only the Python stream is redirected
            saved_fd = None
        saved_stream = sys.stdout
        if saved_fd is not None:
            os.dup2(2, 1)
        sys.stdout = sys.stderr
        try:
            yield
        finally:
            sys.stdout.flush()
            sys.stdout = saved_stream
            if saved_fd is not None:
                os.dup2(saved_fd, 1)
                os.close(saved_fd)

    def progress(self, label: str, *, unit: str, every_unit: bool) -> Progress:
        """A progress reporter on standard error (silent with ``--quiet``)."""
        return Progress(label, unit=unit, every_unit=every_unit, enabled=not self.quiet)


class Progress:
    """Progress of one command on standard error.

    On a terminal with tqdm a bar; otherwise a line per phase, and per unit of work
    (``every_unit``) or at most one line every :attr:`interval` seconds.
    """

    interval = 2.0

    def __init__(self, label: str, *, unit: str, every_unit: bool, enabled: bool = True) -> None:
        self.label, self.unit, self.every_unit, self.enabled = label, unit, every_unit, enabled
        self._bar: Any = None
        self._last = time.monotonic()
        self._tty = enabled and sys.stderr.isatty()

    def phase(self, text: str) -> None:
        """A phase starts (set-up, compiling, running)."""
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.set_description_str(f"{self.label}: {text}")
            return
        print(f"{self.label}: {text}", file=sys.stderr, flush=True)

    def update(self, done: int, total: int, note: str = "") -> None:
        """``done`` of ``total`` units finished (``note`` describes the last one)."""
        if not self.enabled:
            return
        if self._tty and self._bar is None:
            self._bar = _tqdm(total, self.label, self.unit)
        if self._bar is not None:
            self._bar.total = total
            self._bar.update(done - self._bar.n)
            return
        now = time.monotonic()
        if self.every_unit or done == total or now - self._last >= self.interval:
            self._last = now
            tail = f": {note}" if note else ""
            print(f"{self.label}: {done}/{total} {self.unit}s{tail}", file=sys.stderr,
                  flush=True)

    def close(self) -> None:
        """Remove the bar."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None


def _tqdm(total: int, label: str, unit: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=label, unit=unit, leave=False, file=sys.stderr)


# -- numbers for people ------------------------------------------------------------------------

def seconds(value: float | None, missing: str) -> str:
    """A time in seconds with one or two decimals (``"12.3 s"``, ``"0.25 s"``); ``missing``
    when there is none."""
    if value is None:
        return missing
    text = f"{value:.2f}"
    if text.endswith("0"):
        text = text[:-1]
    return f"{text} s"


def distance(value: float | None, missing: str) -> str:
    """A length in mm below 1 cm, in cm below 1 m, else in m, to three significant figures
    at most (``"4.5 cm"``); ``missing`` when there is none."""
    if value is None:
        return missing
    if abs(value) < 0.01:
        return f"{1e3 * value:.1f} mm"
    if abs(value) < 1.0:
        return f"{1e2 * value:.1f} cm"
    return f"{value:.2f} m"


def milliseconds(value: float | None) -> str:
    """A duration in ms: one decimal below 10 ms, none above (``"3.2 ms"``, ``"330 ms"``)."""
    if value is None or value != value:
        return "n/a"
    return f"{value:.1f} ms" if value < 10 else f"{value:.0f} ms"


def count(part: int, whole: int, what: str) -> str:
    """``"5/5 landed"``."""
    return f"{part}/{whole} {what}"
