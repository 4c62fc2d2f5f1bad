"""What every process of a run shares: its zenoh session, liveliness, the start handshake.

The session is in peer mode with multicast scouting off. The launcher listens on
``tcp/127.0.0.1:<port>``; every other process listens on ``tcp/127.0.0.1:0`` (a port the
system picks) and connects to the launcher, and gossip over those links lets the peers find
and connect to each other, still on 127.0.0.1 only. With ``connect`` (a router, e.g.
``tcp/host:7447``, or an outside peer listening there) every process connects there too.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ltv_mpc.errors import ConfigError, SimulationError, abbreviated, bad_value
from sim.transport.codec import Keys, name_in
from sim.transport.endpoints import ENDPOINT_FORM, endpoint_problem

logger = logging.getLogger(__name__)

#: The only host the default configuration listens on or connects to.
LOCALHOST = "127.0.0.1"


def check_endpoint(field: str, text: object) -> str:
    """A zenoh endpoint the transport can open (:func:`sim.transport.endpoints.endpoint_problem`),
    returned unchanged.

    Raises
    ------
    ConfigError
        Naming ``field`` (e.g. ``connect``), the value and
        :data:`~sim.transport.endpoints.ENDPOINT_FORM`.
    """
    problem = endpoint_problem(text)
    if problem is not None:
        raise ConfigError(f"{field}: got {abbreviated(text)} ({problem}), "
                          f"expected {ENDPOINT_FORM}")
    assert isinstance(text, str)
    return text


class TransportError(SimulationError):
    """A process of the run failed or timed out, or zenoh is missing (the command line exits
    with code 1; the records up to the failure are in the run folder)."""


def import_zenoh() -> Any:
    """The ``zenoh`` module, or :class:`TransportError` naming the package to install."""
    try:
        import zenoh
    except ImportError as exc:  # optional dependency
        raise TransportError("the zenoh transport needs eclipse-zenoh: "
                             "pip install 'ltv-mpc[transport]'") from exc
    return zenoh


@dataclass(frozen=True, kw_only=True)
class FlyConfig:
    """What the launcher tells every process (written to ``fly.json`` in the run folder).

    Attributes
    ----------
    run
        Run id (one key segment).
    scenario_file
        The scenario as run (TOML), path.
    out_dir
        The run folder, path.
    realtime
        Wall clock (``True``) or lock-step on the plant's clock.
    listen
        Endpoints a process other than the launcher listens on.
    connect
        Endpoints every process other than the launcher connects to.
    safe_height
        Height above the deck that a lander whose platform is gone holds, in metres.
    ready_timeout
        Seconds to wait for every process to warm up.
    step_timeout
        Lock-step only: seconds to wait for a message before a process gives up on it.
    """

    run: str
    scenario_file: str
    out_dir: str
    realtime: bool
    listen: tuple[str, ...]
    connect: tuple[str, ...]
    safe_height: float = 1.0
    ready_timeout: float = 600.0
    step_timeout: float = 60.0

    def __post_init__(self) -> None:
        Keys(self.run)
        if not self.safe_height > 0.0:
            raise bad_value("safe_height", self.safe_height, "a height > 0 m")
        for name in ("ready_timeout", "step_timeout"):
            if not getattr(self, name) > 0.0:
                raise bad_value(name, getattr(self, name), "a positive number of seconds")

    def dumps(self) -> str:
        """JSON text."""
        return json.dumps({k: list(v) if isinstance(v, tuple) else v
                           for k, v in self.__dict__.items()}, indent=2)

    @classmethod
    def load(cls, path: str | Path) -> FlyConfig:
        """Read ``fly.json``."""
        data = json.loads(Path(path).read_text(encoding="utf-8"))
        data["listen"] = tuple(data["listen"])
        data["connect"] = tuple(data["connect"])
        return cls(**data)


def zenoh_config(*, listen: Sequence[str], connect: Sequence[str]) -> Any:
    """A zenoh peer configuration with multicast scouting off and explicit endpoints."""
    zenoh = import_zenoh()
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    return conf


def setup_logging(out_dir: str | Path, name: str) -> None:
    """Log to ``<out_dir>/logs/<name>.log``."""
    folder = Path(out_dir) / "logs"
    folder.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(filename=folder / f"{name}.log", level=logging.INFO,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s", force=True)


class Presence:
    """The set of live processes of a run, from their liveliness tokens.

    ``on_change(name, alive)`` is called from zenoh's thread on every change.
    """

    def __init__(self, session: Any, keys: Keys,
                 on_change: Callable[[str, bool], None] | None = None) -> None:
        self.alive: set[str] = set()
        self.gone: dict[str, float] = {}
        self.cond = threading.Condition()
        self._on_change = on_change
        self._sub = session.liveliness().declare_subscriber(keys.all_alive, self._sample,
                                                            history=True)

    def _sample(self, sample: Any) -> None:
        name = name_in(str(sample.key_expr))
        alive = "PUT" in str(sample.kind)
        with self.cond:
            if alive:
                self.alive.add(name)
            else:
                self.alive.discard(name)
                self.gone.setdefault(name, time.time())
            self.cond.notify_all()
        if self._on_change is not None:
            self._on_change(name, alive)

    def wait_for(self, names: Sequence[str], timeout: float) -> bool:
        """Wait until every one of ``names`` is alive; ``False`` on timeout."""
        deadline = time.monotonic() + timeout
        with self.cond:
            while not set(names) <= self.alive:
                left = deadline - time.monotonic()
                if left <= 0.0:
                    return False
                self.cond.wait(left)
        return True


class StartSignal:
    """Waits for the launcher's start message (the wall time ``t0`` of step 0)."""

    def __init__(self, session: Any, keys: Keys) -> None:
        self.t0: float | None = None
        self._event = threading.Event()
        self._sub = session.declare_subscriber(keys.start, self._sample)

    def _sample(self, sample: Any) -> None:
        self.t0 = float(json.loads(bytes(sample.payload.to_bytes()).decode())["t0"])
        self._event.set()

    def wait(self, timeout: float) -> float:
        """``t0``, or :class:`TransportError` after ``timeout`` seconds."""
        if not self._event.wait(timeout):
            raise TransportError(f"no start signal within {timeout:g} s")
        assert self.t0 is not None
        return self.t0


def parent_alive(parent_pid: int) -> bool:
    """Whether the launcher that started this process still runs."""
    return os.getppid() == parent_pid
