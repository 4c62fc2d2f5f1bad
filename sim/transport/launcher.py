"""``ltv-mpc fly``: start the plant and one process per agent, run the clock, stop them all.

1. The launcher writes ``scenario.toml`` and ``fly.json`` into the run folder, opens its own
   zenoh session (listening on ``tcp/127.0.0.1:<free port>``, the hub every process connects
   to, besides the ``--connect`` endpoints), and starts the processes in
   their own sessions (so that a Ctrl-C at the terminal reaches the launcher only), with
   their output in ``logs/<name>.out`` and a lifeline (:mod:`sim.transport.lifeline`).
2. Warm-up handshake: every process builds and warms its kernels, declares its liveliness
   token, waits for every other process's token, and says ``ready``; the launcher then puts
   the start (the wall time ``t0`` of step 0, a little ahead).
3. It watches: ``--kill AGENT@T`` sends SIGKILL to that agent once the plant's clock reaches
   ``T``; a process that exits early is recorded; the plant ends the run.
4. Whatever happens (an error, Ctrl-C), every process it started is terminated, then killed,
   and waited for; the summary is written from the processes' records.
"""

from __future__ import annotations

import contextlib
import logging
import os
import secrets
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np

from ltv_mpc.errors import ConfigError, bad_value
from sim.agent import make_model
from sim.results import dumps_json, write_summary
from sim.runner import _stats, constraint_violation, failure_reason
from sim.scenario import Scenario, dumps, initial_state
from sim.transport.codec import Keys, agent_name, decode_attachment
from sim.transport.lifeline import PARENT_ENV
from sim.transport.session import (
    LOCALHOST,
    FlyConfig,
    Presence,
    TransportError,
    check_endpoint,
    import_zenoh,
    zenoh_config,
)

logger = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class Kill:
    """``--kill AGENT@T``: SIGKILL agent ``agent`` once the plant's clock reaches ``t`` (s)."""

    agent: int
    t: float

    @classmethod
    def parse(cls, text: str) -> Kill:
        """``"1@2.5"`` or ``"agent1@2.5"``."""
        name, sep, when = str(text).partition("@")
        name = name.removeprefix("agent")
        try:
            agent, t = int(name), float(when)
        except ValueError:
            raise bad_value("--kill", text, "AGENT@T, e.g. 1@2.5 or agent1@2.5") from None
        if not sep or agent < 0 or not np.isfinite(t) or t < 0.0:
            raise bad_value("--kill", text, "AGENT@T with AGENT >= 0 and T >= 0 s")
        return cls(agent=agent, t=t)


@dataclass(frozen=True, kw_only=True)
class FlyResult:
    """The outcome of :func:`fly`: the summary (also ``summary.json``) and the run folder."""

    summary: dict[str, Any]
    out_dir: Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((LOCALHOST, 0))
        return int(sock.getsockname()[1])


def check_scenario(s: Scenario, kills: Sequence[Kill]) -> None:
    """What the transport does not carry yet, as a :class:`ltv_mpc.ConfigError`."""
    if s.network.resend != "none":
        raise bad_value("network.resend", s.network.resend, "'none' with ltv-mpc fly")
    if s.network.duplicate != 0.0:
        raise bad_value("network.duplicate", s.network.duplicate, "0 with ltv-mpc fly")
    g = s.groups[0]
    if len(s.groups) != 1 or g.platform is None or len(g.landers) != 1:
        pads = sum(x.platform is None for x in s.groups)
        got = (f"{len(s.groups)} group(s), {sum(len(x.landers) for x in s.groups)} lander(s)"
               + (f", {pads} static pad(s)" if pads else ""))
        raise ConfigError(f"agent: got {got}, expected one lander on one platform agent with "
                          "ltv-mpc fly (fleets and static pads run in ltv-mpc simulate)")
    if s.landing.guarded:
        raise bad_value("landing.mode", s.landing.mode, "'direct' with ltv-mpc fly (the descent "
                        "guard runs in ltv-mpc simulate; add [landing] mode = \"direct\")")
    if any(s.agents[q].pad != (0.0, 0.0) for q in g.landers):
        raise bad_value("agent.pad", [s.agents[q].pad for q in g.landers],
                        "[0, 0] with ltv-mpc fly")
    for kill in kills:
        if kill.agent >= len(s.agents):
            raise bad_value("--kill", f"{kill.agent}@{kill.t:g}",
                            f"an agent index below {len(s.agents)}")


def fly(scenario: Scenario, *, out_dir: str | Path, realtime: bool = False,
        connect: Sequence[str] = (), kills: Sequence[Kill] = (), safe_height: float = 1.0,
        ready_timeout: float = 600.0, step_timeout: float = 60.0,
        on_progress: Callable[[str], None] | None = None,
        run_id: str | None = None) -> FlyResult:
    """Run ``scenario`` with one OS process per agent and one plant process over zenoh.

    Parameters
    ----------
    scenario
        What to run.
    out_dir
        The run folder: ``scenario.toml``, ``fly.json``, ``logs/``, the processes' records
        and ``summary.json``.
    realtime
        Step on the wall clock at ``1 / dt`` (``True``) or in lock-step on the plant's clock.
    connect
        Router endpoints (``tcp/host:7447``); empty for peer mode on 127.0.0.1.
    kills
        Agents to SIGKILL during the run.
    safe_height
        Height above the deck, in metres, that a lander holds when its platform is gone.
    ready_timeout, step_timeout
        Seconds to wait for the warm-up of every process, and (lock-step) for one message.
    run_id
        The run's key segment; default ``<scenario>-<6 hex digits>``.

    Returns
    -------
    FlyResult

    Raises
    ------
    TransportError
        A process failed before the run started, or the run did not end in time.
    """
    check_scenario(scenario, kills)
    for endpoint in connect:
        check_endpoint("connect", endpoint)
    out = Path(out_dir)
    (out / "logs").mkdir(parents=True, exist_ok=True)
    (out / "scenario.toml").write_text(dumps(scenario), encoding="utf-8")
    run = run_id or f"{scenario.name}-{secrets.token_hex(3)}"
    keys = Keys(run)
    hub = f"tcp/{LOCALHOST}:{free_port()}"
    own_listen, cfg_listen, cfg_connect = (hub,), (f"tcp/{LOCALHOST}:0",), (hub, *connect)
    cfg = FlyConfig(run=run, scenario_file=str((out / "scenario.toml").resolve()),
                    out_dir=str(out.resolve()), realtime=realtime, listen=cfg_listen,
                    connect=cfg_connect, safe_height=safe_height, ready_timeout=ready_timeout,
                    step_timeout=step_timeout)
    (out / "fly.json").write_text(cfg.dumps(), encoding="utf-8")
    write_summary(out / "summary.json", {"scenario": scenario.name, "complete": False,
                                         "incomplete_reason": "running"})
    zenoh = import_zenoh()
    session = zenoh.open(zenoh_config(listen=own_listen, connect=tuple(connect)))
    procs: dict[str, subprocess.Popen[bytes]] = {}
    logs: list[IO[bytes]] = []
    events: dict[str, Any] = {"kills": [], "exits": {}}
    reason: str | None = None
    try:
        watch = _Watch(session, keys, [agent_name(i) for i in range(len(scenario.agents))])
        procs = _start(cfg, len(scenario.agents), out, logs)
        if on_progress is not None:
            on_progress(f"{scenario.name}: {len(procs)} processes warming up (the first start "
                        "compiles kernels)")
        watch.wait_ready(procs, ready_timeout)
        session.put(keys.start, dumps_json({"t0": time.time() + 0.3}).encode())
        _supervise(procs, watch, kills, scenario, events, step_timeout, on_progress)
    except BaseException as exc:
        reason = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
        raise
    finally:
        events["exits"].update(stop_all(procs))
        for f in logs:
            f.close()
        session.close()
        summary = _summary_or_reason(scenario, cfg, out, events, reason)
        write_summary(out / "summary.json", summary)
    return FlyResult(summary=summary, out_dir=out)


class _Watch:
    """The launcher's view of the run: ready processes, live tokens, the plant's clock."""

    def __init__(self, session: Any, keys: Keys, agents: list[str]) -> None:
        self.names = ["plant", *agents]
        self.ready: set[str] = set()
        self.t = -1.0
        self.cond = threading.Condition()
        self.presence = Presence(session, keys)
        self._subs = [session.declare_subscriber(f"{keys.prefix}/*/ready", self._on_ready),
                      session.declare_subscriber(keys.state(0), self._on_state)]

    def _on_ready(self, sample: Any) -> None:
        with self.cond:
            self.ready.add(str(sample.key_expr).split("/")[2])
            self.cond.notify_all()

    def _on_state(self, sample: Any) -> None:
        att = decode_attachment(sample.attachment.to_bytes() if sample.attachment else None)
        with self.cond:
            self.t = max(self.t, float(att.get("t", -1.0)))
            self.cond.notify_all()

    def wait_ready(self, procs: dict[str, subprocess.Popen[bytes]], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        with self.cond:
            while not set(self.names) <= self.ready:
                for name, p in procs.items():
                    if p.poll() is not None:
                        raise TransportError(f"{name} exited with code {p.returncode} during "
                                             f"the warm-up (see logs/{name}.log)")
                if time.monotonic() > deadline:
                    raise TransportError(f"not ready within {timeout:g} s: "
                                         f"{sorted(set(self.names) - self.ready)}")
                self.cond.wait(0.5)


def _start(cfg: FlyConfig, n_agents: int, out: Path,
           logs: list[IO[bytes]]) -> dict[str, subprocess.Popen[bytes]]:
    fly_json = str(out.resolve() / "fly.json")
    entry = [sys.executable, "-m", "sim.transport.lifeline"]
    commands = {"plant": [*entry, "plant", fly_json]}
    for i in range(n_agents):
        commands[agent_name(i)] = [*entry, "agent", fly_json, str(i)]
    env = {**os.environ, PARENT_ENV: str(os.getpid())}
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for name, command in commands.items():
        log = (out / "logs" / f"{name}.out").open("wb")
        logs.append(log)
        procs[name] = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT,
                                       stdin=subprocess.DEVNULL, start_new_session=True,
                                       env=env)
        logger.info("started %s (pid %d)", name, procs[name].pid)
    return procs


def _supervise(procs: dict[str, subprocess.Popen[bytes]], watch: _Watch, kills: Sequence[Kill],
               s: Scenario, events: dict[str, Any], step_timeout: float,
               on_progress: Callable[[str], None] | None = None) -> None:
    """Until the plant exits: carry out the kills, note early exits, report the plant's clock
    (``on_progress``, at most once a second of wall time)."""
    pending = sorted(kills, key=lambda k: k.t)
    next_report = time.monotonic() + 1.0
    limit = time.monotonic() + 4.0 * s.duration + 2.0 * step_timeout + 60.0
    while procs["plant"].poll() is None:
        if time.monotonic() > limit:
            raise TransportError("the plant did not end the run in time")
        with watch.cond:
            watch.cond.wait(0.05)
            t = watch.t
        if on_progress is not None and time.monotonic() >= next_report:
            on_progress(f"{s.name}: plant at t = {t:.1f} s of {s.duration:g} s")
            next_report = time.monotonic() + 1.0
        while pending and t >= pending[0].t:
            kill = pending.pop(0)
            p = procs[agent_name(kill.agent)]
            if p.poll() is None:
                p.send_signal(signal.SIGKILL)
                events["kills"].append({"agent": kill.agent, "name": agent_name(kill.agent),
                                        "requested_t": kill.t, "plant_t": t})
    deadline = time.monotonic() + 30.0
    for p in procs.values():
        with contextlib.suppress(subprocess.TimeoutExpired):
            p.wait(timeout=max(0.1, deadline - time.monotonic()))


def stop_all(procs: dict[str, subprocess.Popen[bytes]], grace: float = 3.0) -> dict[str, int]:
    """Terminate, then kill, every process still running; wait for all. Returns exit codes."""
    for p in procs.values():
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                p.terminate()
    deadline = time.monotonic() + grace
    for p in procs.values():
        try:
            p.wait(timeout=max(0.05, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                p.kill()
            p.wait()
    return {name: int(p.returncode) for name, p in procs.items()}


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    import json

    if not path.exists():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        with contextlib.suppress(ValueError):  # a process killed mid-line
            rows.append(json.loads(line))
    return rows


def _read_json(path: Path) -> dict[str, Any]:
    import json

    if not path.exists():
        return {}
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except ValueError:
        return {}
    return value if isinstance(value, dict) else {}


def _summary_or_reason(s: Scenario, cfg: FlyConfig, out: Path, events: dict[str, Any],
                       reason: str | None) -> dict[str, Any]:
    try:
        return build_summary(s, cfg, out, events, incomplete_reason=reason)
    except (KeyError, ValueError, TypeError, IndexError) as exc:
        logger.exception("summary of %s", out)
        return {"scenario": s.name, "complete": False,
                "incomplete_reason": reason or f"no summary: {exc}"}


def build_summary(s: Scenario, cfg: FlyConfig, out: Path, events: dict[str, Any], *,
                  incomplete_reason: str | None = None) -> dict[str, Any]:
    """The summary of a ``fly`` run from the records in ``out``.

    The keys shared with :func:`sim.runner.summarize` mean the same; ``messages_sent``
    counts every theta message an agent sent, ``messages_on_wire`` those put on the theta key
    (``messages_lost`` were dropped at the sender). Per agent: ``step_ms`` (the Algorithm-1
    work, steps after the first), ``deadline_misses``, ``theta_latency_ms`` (from the send
    stamps of the theta messages it received), ``state_latency_ms`` (plant to agent),
    ``held_inputs`` (steps at which the plant held its previous input), ``outcome`` and
    ``reason``.
    """
    plant = _read_json(out / "plant.json")
    steps_rows = _read_jsonl(out / "plant.jsonl")
    models = [make_model(a.kind) for a in s.agents]
    records = [_read_jsonl(out / f"{agent_name(i)}.jsonl") for i in range(len(models))]
    finals = [_read_json(out / f"{agent_name(i)}.json") for i in range(len(models))]
    complete = incomplete_reason is None and bool(plant.get("complete"))
    if incomplete_reason is None and not plant.get("complete"):
        code = events.get("exits", {}).get("plant")
        incomplete_reason = (f"the plant did not complete the run (exit code {code}; see "
                             "logs/plant.log)")
    rendezvous_k = plant.get("rendezvous_k")
    touchdown = plant.get("touchdown")
    steps = int(plant.get("steps", len(steps_rows)))
    messages = [m for rows in records for r in rows for m in r["messages"]]
    lost = sum(bool(m["lost"]) for m in messages)
    theta0 = _theta0(s, models)
    theta_final = _theta_final(records[0], rendezvous_k, theta0)
    negotiation_steps = steps if rendezvous_k is None else int(rendezvous_k) + 1
    deaths = _deaths(plant, events)
    agents = [_agent_row(i, m, records[i], finals[i], plant, steps_rows, touchdown, deaths)
              for i, m in enumerate(models)]
    periodic = len(models) * negotiation_steps
    summary: dict[str, Any] = {
        "scenario": s.name, "transport": "zenoh", "run": cfg.run,
        "key_prefix": Keys(cfg.run).prefix, "endpoints": list(cfg.connect),
        "clock": "realtime" if cfg.realtime else "lock-step",
        "complete": complete, "incomplete_reason": incomplete_reason,
        "terminal": s.terminal, "solver": s.solver, "mode": s.mode,
        "rendezvous": rendezvous_k is not None,
        "rendezvous_time": None if rendezvous_k is None else round(rendezvous_k * s.dt, 9),
        "touchdown": touchdown is not None,
        "touchdown_time": None if touchdown is None else touchdown["time"],
        "landed": bool(touchdown is not None and touchdown["landed"]),
        "landing_offset_xy": None if touchdown is None else touchdown["offset_xy"],
        "steps": steps, "negotiation_steps": negotiation_steps,
        "theta_initial": theta0.tolist(), "theta_final": theta_final,
        "theta_updates": sum(int(r["updated"]) for rows in records for r in rows),
        "messages_sent": len(messages), "messages_on_wire": len(messages) - lost,
        "messages_lost": lost, "messages_periodic": periodic,
        "message_ratio": len(messages) / periodic if periodic else None,
        "network": {"delay_steps": s.network.delay_steps, "loss": s.network.loss,
                    "seed": s.network.seed},
        "max_constraint_violation": _violation(models, steps_rows),
        "deaths": deaths, "exit_codes": events.get("exits", {}),
        "agents": agents,
    }
    summary["failure_reason"] = failure_reason(summary)
    return summary


def _theta0(s: Scenario, models: list[Any]) -> np.ndarray:
    from sim.rendezvous import ThetaSet, initial_theta

    states = [initial_state(m, a) for m, a in zip(models, s.agents, strict=True)]
    return initial_theta([m.C @ x for m, x in zip(models, states, strict=True)],
                         [a.weight for a in s.agents],
                         ThetaSet(platform_height=s.platform_height, box=s.theta_box))


def _theta_final(rows: list[dict[str, Any]], rendezvous_k: int | None,
                 theta0: np.ndarray) -> list[float]:
    """Agent 0's theta after the rendezvous step (after its last step without one)."""
    for r in rows:
        if rendezvous_k is not None and r["k"] == rendezvous_k:
            return list(r["theta_next"])
    return list(rows[-1]["theta_next"]) if rows else theta0.tolist()


def _deaths(plant: dict[str, Any], events: dict[str, Any]) -> list[dict[str, Any]]:
    """Who died when (the plant's clock when its token vanished), and how (exit code)."""
    killed = {k["agent"] for k in events.get("kills", [])}
    exits = events.get("exits", {})
    rows = []
    for d in plant.get("deaths", []):
        code = exits.get(d["name"])
        if code is not None and code < 0:
            how = f"killed by signal {-code}"
        elif code:
            how = f"exited with code {code}"
        else:
            how = "exited"
        if d["agent"] in killed:
            how += " (--kill)"
        rows.append({"agent": d["agent"], "name": d["name"], "t": d["t"], "step": d["step"],
                     "how": how, "exit_code": code})
    return rows


def _agent_row(i: int, model: Any, rows: list[dict[str, Any]], final: dict[str, Any],
               plant: dict[str, Any], steps_rows: list[dict[str, Any]],
               touchdown: dict[str, Any] | None, deaths: list[dict[str, Any]]) -> dict[str, Any]:
    death = next((d for d in deaths if d["agent"] == i), None)
    held = plant.get("held_inputs", [0] * (i + 1))
    if death is not None:
        outcome, reason = "dead", f"{death['how']} at t = {death['t']:.2f} s"
        if touchdown is not None and touchdown["agent"] == i:
            reason += (f"; its vehicle, holding its last input, touched down at t = "
                       f"{touchdown['time']:.2f} s "
                       f"{'on' if touchdown['landed'] else 'off'} the platform")
    elif model.role == "lander":
        if touchdown is not None and touchdown["agent"] == i:
            outcome = "landed" if touchdown["landed"] else "off the platform"
            reason = None
        else:
            outcome = "airborne"
            reason = final.get("hold_reason") or "no touchdown within the duration"
    else:
        outcome, reason = "afloat", None
    return {
        "name": agent_name(i), "kind": model.kind, "role": model.role,
        "outcome": outcome, "reason": reason,
        "steps": len(rows),
        "theta_updates": sum(int(r["updated"]) for r in rows),
        "messages_sent": sum(len(r["messages"]) for r in rows),
        "final_output": _final_output(model, i, plant, steps_rows),
        "step_ms": _stats(np.array([r["step_ms"] for r in rows[1:]], dtype=float)),
        "first_step_ms": rows[0]["step_ms"] if rows else None,
        "deadline_misses": int(final.get("deadline_misses", 0)),
        "skipped_states": int(final.get("skipped_states", 0)),
        "theta_latency_ms": _stats(np.array(final.get("theta_latency_ms", []), dtype=float)),
        "theta_messages_received": len(final.get("theta_latency_ms", [])),
        "state_latency_ms": _stats(np.array(final.get("state_latency_ms", []), dtype=float)),
        "held_inputs": int(held[i]) if i < len(held) else None,
    }


def _final_output(model: Any, i: int, plant: dict[str, Any],
                  rows: list[dict[str, Any]]) -> list[float] | None:
    final_states = plant.get("final_states")
    x = final_states[i] if final_states else (rows[-1]["x"][i] if rows else None)
    return None if x is None else (model.C @ np.asarray(x, dtype=float)).tolist()


def _violation(models: list[Any], rows: list[dict[str, Any]]) -> float:
    if not rows:
        return 0.0
    worst = 0.0
    for i, m in enumerate(models):
        X = np.array([r["x"][i] for r in rows], dtype=float)
        U = np.array([r["u"][i] for r in rows], dtype=float)
        worst = max(worst, constraint_violation(m, X, U))
    return worst
