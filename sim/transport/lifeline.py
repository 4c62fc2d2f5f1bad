"""Entry point of the processes the launcher starts: first a lifeline to it, then the work.

``python -m sim.transport.lifeline agent FLY.json INDEX`` or ``... plant FLY.json``.

Before anything heavy is imported, the process asks Linux to SIGKILL it when its parent dies
(``prctl(PR_SET_PDEATHSIG)``), then checks that its parent is still the launcher named in
``LTV_MPC_FLY_PARENT`` (had the launcher died first, the signal would never come), so that no
process outlives a launcher killed with ``kill -9``. Elsewhere the processes also watch their
parent and exit when it is gone.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

#: Environment variable holding the launcher's pid.
PARENT_ENV = "LTV_MPC_FLY_PARENT"


def die_with_parent() -> None:
    """Linux: deliver SIGKILL to this process when its parent dies (``prctl``)."""
    try:
        import ctypes
        import signal

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):  # not Linux: the processes watch their parent instead
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Set the lifeline, then run the agent or plant process; returns its exit code."""
    args = list(sys.argv[1:] if argv is None else argv)
    die_with_parent()
    parent = os.environ.get(PARENT_ENV)
    if parent is not None and os.getppid() != int(parent):
        return 1  # the launcher is already gone
    if args[:1] == ["agent"]:
        from sim.transport.agent_process import main as run
    elif args[:1] == ["plant"]:
        from sim.transport.plant_process import main as run
    else:
        sys.stderr.write("usage: python -m sim.transport.lifeline agent|plant FLY.json [I]\n")
        return 2
    return run(args[1:])


if __name__ == "__main__":
    raise SystemExit(main())
