"""SIGINT and SIGTERM as one exception, so that both stop a command the same way."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Iterator
from types import FrameType


class Interrupted(KeyboardInterrupt):
    """Raised in the main thread when the process receives SIGINT or SIGTERM.

    Attributes
    ----------
    signal_name
        ``"SIGINT"`` or ``"SIGTERM"`` (the runner records it as the reason).
    exit_code
        ``128 +`` the signal number, the shell's convention (130, 143).
    """

    def __init__(self, signum: int) -> None:
        self.signal_name = signal.Signals(signum).name
        self.exit_code = 128 + signum
        super().__init__(f"interrupted by {self.signal_name}")


def _raise(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


@contextlib.contextmanager
def signals_as_interrupts() -> Iterator[None]:
    """While inside, SIGINT and SIGTERM raise :class:`Interrupted` (in the main thread only;
    elsewhere this does nothing); the previous handlers come back afterwards. A signal the
    process ignores (a background job's SIGINT, ``nohup``) stays ignored."""
    previous = {}
    try:
        for s in (signal.SIGINT, signal.SIGTERM):
            if signal.getsignal(s) is not signal.SIG_IGN:
                previous[s] = signal.signal(s, _raise)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def exit_code(exc: KeyboardInterrupt) -> int:
    """130 for Ctrl-C, 143 for SIGTERM."""
    return exc.exit_code if isinstance(exc, Interrupted) else 130


def describe(exc: KeyboardInterrupt) -> str:
    """``"interrupted by SIGTERM"`` or ``"interrupted"``."""
    return str(exc) if isinstance(exc, Interrupted) else "interrupted"
