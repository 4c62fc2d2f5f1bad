"""The disturbance envelope: the largest constant wind each configuration tolerates.

For one agent of a scenario, a configuration (the agent and a terminal mode) and a horizontal
direction ``phi``, the scenario's winds are replaced by one constant acceleration
``a (cos phi, sin phi, 0)`` on that agent over the file's wind window (its first ``[[wind]]``
table's ``start`` and ``stop``), and the magnitude ``a`` is found by bisection on
``[0, max_magnitude]``: the largest ``a`` at which, over the seeds, the landing rate is at least
``landing_rate`` (95 %) **and** every QP of every run was solved (no fallback step, no failed
status). Bisection assumes the property holds below a threshold and fails above it; the
result is the bracket ``[magnitude, first_failure]`` of width at most ``tolerance``.

Alongside, the magnitude at which theta starts being renegotiated: the smallest ``a`` at which
some seed's run sends more theta updates than the same seed without wind (a second bisection
on the same runs where they coincide).

Seeds: a constant wind alone is deterministic, so each seed adds a seeded Gauss-Markov gust
(:class:`sim.disturbances.Gust`, standard deviation ``gust_std`` m/s^2 on each horizontal
axis, correlation time ``gust_tau``) on the same agent over the same window, and offsets the
scenario's own network, gust and fault seeds as in a sweep (:func:`sim.campaign.sweep.seeded`).
With ``gust_std = 0`` and a perfect network every seed gives the same run.

All the runs of one bisection round (every configuration and direction still open, times the
seeds) go to the executor together.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.errors import ConfigError, bad_value
from sim.campaign.executors import Executor, SerialExecutor
from sim.campaign.runs import Progress, RunItem, execute
from sim.campaign.sweep import random_sources, seeded
from sim.scenario import TERMINALS, GustSpec, Scenario, WindSpec
from sim.scenario.schema import MAX_ACCELERATION

_AGENT = re.compile(r"([A-Za-z_]+?)(\d+)")


def agent_label(scenario: Scenario, index: int) -> str:
    """``<kind><index among the agents of its kind>``, e.g. ``quadcopter0``, ``boat0``."""
    kind = scenario.agents[index].kind
    return f"{kind}{sum(a.kind == kind for a in scenario.agents[:index])}"


def resolve_agent(scenario: Scenario, text: str) -> int:
    """The agent index named by ``text``: an index (``"1"``) or a label (``"boat0"``).

    Raises
    ------
    ConfigError
        If no agent has that index or label.
    """
    labels = [agent_label(scenario, i) for i in range(len(scenario.agents))]
    text = str(text).strip()
    if text.isdigit() and int(text) < len(labels):
        return int(text)
    if text in labels:
        return labels.index(text)
    raise bad_value("--agent", text, f"an agent index 0..{len(labels) - 1} or one of "
                    f"{', '.join(labels)}")


@dataclass(frozen=True, kw_only=True)
class EnvelopeConfig:
    """What the envelope measures (see the module docstring).

    Parameters
    ----------
    agents
        Indices of the agents the wind acts on, one configuration each (times ``terminals``).
    terminals
        Terminal modes (``"ellipsoid"``, ``"polytope"``, ``"none"``).
    directions
        Horizontal directions, evenly spaced from 0 (the +x axis), counter-clockwise.
    seeds
        Runs per magnitude (seeds ``0 .. seeds - 1``).
    max_magnitude
        Upper end of the bisection, m/s^2.
    tolerance
        Width of the final bracket, m/s^2.
    landing_rate
        Landing rate over the seeds required at a tolerated magnitude, in (0, 1].
    gust_std, gust_tau
        The seeded gust added to each run: standard deviation per horizontal axis, m/s^2,
        and correlation time, s.
    window
        ``(start, stop)`` of the wind, s; ``None`` for the file's first ``[[wind]]``.
    duration
        Simulated time limit per run, s; ``None`` for the file's.
    """

    agents: tuple[int, ...]
    terminals: tuple[str, ...] = ("ellipsoid", "none")
    directions: int = 16
    seeds: int = 20
    max_magnitude: float = 16.0
    tolerance: float = 0.25
    landing_rate: float = 0.95
    gust_std: float = 1.0
    gust_tau: float = 1.0
    window: tuple[float, float] | None = None
    duration: float | None = None

    def __post_init__(self) -> None:
        if not self.agents or len(set(self.agents)) != len(self.agents):
            raise bad_value("agents", list(self.agents), "distinct agent indices")
        for t in self.terminals:
            if t not in TERMINALS:
                raise bad_value("terminals", t, f"one of {', '.join(TERMINALS)}")
        if not self.terminals or len(set(self.terminals)) != len(self.terminals):
            raise bad_value("terminals", list(self.terminals), "distinct terminal modes")
        for name in ("directions", "seeds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise bad_value(name, value, "an integer >= 1")
        if not (math.isfinite(self.gust_tau) and self.gust_tau > 0):
            raise bad_value("gust_tau", self.gust_tau, "a positive number")
        check_search(self.max_magnitude, self.tolerance, self.gust_std, self.landing_rate)
        if self.window is not None and not (len(self.window) == 2 and 0 <= self.window[0]
                                            < self.window[1]):
            raise bad_value("window", self.window, "(start, stop) with 0 <= start < stop")
        if self.duration is not None and not (math.isfinite(self.duration)
                                              and self.duration > 0):
            raise bad_value("duration", self.duration, "a positive number of seconds")


def check_search(max_magnitude: float, tolerance: float, gust_std: float, landing_rate: float,
                 *, name: Callable[[str], str] = lambda field: field) -> None:
    """Check the search's settings before any run, naming each as ``name(field)`` (the command
    line passes its flags: ``--max-magnitude``).

    The largest magnitude is a wind the scenario accepts (a norm of at most
    :data:`sim.scenario.MAX_ACCELERATION`, as is the norm ``sqrt(2) gust_std`` of the gust's
    std); the tolerance is narrower than the search range ``[0, max_magnitude]`` (else the
    bisection stops at once and reports 0); the landing rate is a fraction in ``(0, 1]``.

    Raises
    ------
    ConfigError
        Naming the first bad setting.
    """
    top = MAX_ACCELERATION
    if not (math.isfinite(max_magnitude) and 0 < max_magnitude <= top):
        raise bad_value(name("max_magnitude"), max_magnitude,
                        f"a positive number at most {top:g} m/s^2 (the largest wind a scenario "
                        "accepts)")
    if not (math.isfinite(tolerance) and 0 < tolerance < max_magnitude):
        raise bad_value(name("tolerance"), tolerance,
                        f"a positive number below {name('max_magnitude')} = {max_magnitude:g} "
                        f"m/s^2 (the width of the search range [0, {max_magnitude:g}])")
    gust_top = top / math.sqrt(2.0)
    if not (math.isfinite(gust_std) and 0 <= gust_std <= gust_top):
        raise bad_value(name("gust_std"), gust_std,
                        f"a non-negative number at most {gust_top:.4g} m/s^2 per axis (a gust "
                        f"std of norm at most {top:g})")
    if not (math.isfinite(landing_rate) and 0 < landing_rate <= 1):
        raise bad_value(name("landing_rate"), landing_rate, "a fraction in (0, 1]")


def wind_window(scenario: Scenario, config: EnvelopeConfig) -> tuple[float, float]:
    """The wind's ``(start, stop)``: the config's, else the file's first ``[[wind]]``."""
    if config.window is not None:
        return (float(config.window[0]), float(config.window[1]))
    if not scenario.winds:
        raise ConfigError(f"envelope: scenario {scenario.name!r} has no [[wind]] table to take "
                          "the wind window from; give --window START:STOP")
    return (float(scenario.winds[0].start), float(scenario.winds[0].stop))


def envelope_scenario(scenario: Scenario, config: EnvelopeConfig, *, agent: int, terminal: str,
                      direction: float, magnitude: float, seed: int) -> Scenario:
    """The run of one configuration, direction (rad), magnitude (m/s^2) and seed."""
    start, stop = wind_window(scenario, config)
    wind = WindSpec(agent=agent, start=start, stop=stop,
                    acceleration=(float(magnitude * math.cos(direction)),
                                  float(magnitude * math.sin(direction)), 0.0))
    gusts = scenario.gusts
    if config.gust_std > 0:
        gusts = (*gusts, GustSpec(agent=agent, start=start, stop=stop,
                                  std=(config.gust_std, config.gust_std, 0.0),
                                  tau=config.gust_tau, seed=0))
    changes: dict[str, Any] = {"terminal": terminal, "winds": (wind,), "gusts": gusts}
    if config.duration is not None:
        changes["duration"] = config.duration
    return seeded(scenario.replace(**changes), seed)


@dataclass
class _Search:
    """A bisection bracket: ``lo`` known good, ``hi`` known bad (or ``None``)."""

    lo: float
    hi: float | None
    done: bool = False

    def next(self, tolerance: float) -> float | None:
        if self.done or self.hi is None or self.hi - self.lo <= tolerance:
            self.done = True
            return None
        return round((self.lo + self.hi) / 2, 9)

    def update(self, magnitude: float, ok: bool) -> None:
        if ok:
            self.lo = max(self.lo, magnitude)
        else:
            self.hi = magnitude if self.hi is None else min(self.hi, magnitude)


def _evaluate(rows: Sequence[Mapping[str, Any]], required: float) -> dict[str, Any]:
    landed = float(np.mean([bool(r["landed"]) for r in rows]))
    solved = all(bool(r["feasible_all_steps"]) for r in rows)
    return {"landing_rate": landed, "all_qps_solved": solved,
            "ok": landed >= required - 1e-12 and solved,
            "theta_updates": [int(r["theta_updates"] or 0) for r in
                              sorted(rows, key=lambda r: r["seed"])],
            "errors": sum(str(r["reason"]).startswith("error") for r in rows)}


def run_envelope(scenario: Scenario, config: EnvelopeConfig, *,
                 executor: Executor | None = None, progress: Progress | None = None
                 ) -> dict[str, Any]:
    """Measure the envelope; return the JSON-ready result.

    Returns
    -------
    dict
        ``rows``: one per configuration and direction (``agent``, ``terminal``,
        ``direction_deg``, ``magnitude`` (largest tolerated), ``first_failure`` (smallest
        magnitude found not tolerated, ``None`` when ``max_magnitude`` is tolerated),
        ``capped``, ``limited_by`` (``"landing"``, ``"qp"`` or both at ``first_failure``),
        ``renegotiation`` (smallest magnitude found with extra theta updates, ``None`` if none
        up to ``max_magnitude``), ``renegotiation_lower``); ``evaluations``: every magnitude
        run; ``window``, ``seeds_vary``, ``runs`` and the config.
    """
    executor = executor if executor is not None else SerialExecutor()
    window = wind_window(scenario, config)
    configs = [(a, t) for a in config.agents for t in config.terminals]
    directions = [2 * math.pi * k / config.directions for k in range(config.directions)]
    cache: dict[tuple[int, int, float], dict[str, Any]] = {}
    runs = 0

    def run_round(keys: set[tuple[int, int, float]]) -> None:
        nonlocal runs
        keys = {k for k in keys if k not in cache}
        if not keys:
            return
        items: list[RunItem] = []
        key_of: dict[int, tuple[int, int, float]] = {}
        for key in sorted(keys):
            c, d, a = key
            agent, terminal = configs[c]
            for seed in range(config.seeds):
                run = len(items)
                key_of[run] = key
                items.append(RunItem(run=run, seed=seed, scenario=envelope_scenario(
                    scenario, config, agent=agent, terminal=terminal,
                    direction=directions[max(d, 0)], magnitude=a, seed=seed)))
        got: dict[tuple[int, int, float], list[dict[str, Any]]] = {k: [] for k in keys}
        total = runs + len(items)

        def on_row(row: dict[str, Any], _arrays: Any) -> None:
            got[key_of[row["run"]]].append(row)

        execute(items, executor, on_row=on_row, done_before=runs, total=total,
                progress=progress)
        runs = total
        for key, rows in got.items():
            cache[key] = _evaluate(rows, config.landing_rate)

    top = float(config.max_magnitude)
    # round 0: no wind (the same for every direction: d = -1) and the largest magnitude
    run_round({(c, -1, 0.0) for c in range(len(configs))}
              | {(c, d, top) for c in range(len(configs)) for d in range(len(directions))})
    land: dict[tuple[int, int], _Search] = {}
    reneg: dict[tuple[int, int], _Search] = {}
    for c in range(len(configs)):
        base = cache[(c, -1, 0.0)]
        for d in range(len(directions)):
            at_top = cache[(c, d, top)]
            land[(c, d)] = (_Search(0.0, 0.0, done=True) if not base["ok"]
                            else _Search(top, None) if at_top["ok"] else _Search(0.0, top))
            reneg[(c, d)] = (_Search(top, None) if _same_updates(at_top, base)
                             else _Search(0.0, top))
    while True:
        wanted: dict[tuple[int, int, float], None] = {}
        for (c, d), search in [*land.items(), *reneg.items()]:
            mid = search.next(config.tolerance)
            if mid is not None:
                wanted[(c, d, mid)] = None
        if not wanted:
            break
        run_round(set(wanted))
        for (c, d), search in land.items():
            mid = search.next(config.tolerance)
            if mid is not None and (c, d, mid) in cache:
                search.update(mid, cache[(c, d, mid)]["ok"])
        for (c, d), search in reneg.items():
            mid = search.next(config.tolerance)
            if mid is not None and (c, d, mid) in cache:
                search.update(mid, _same_updates(cache[(c, d, mid)], cache[(c, -1, 0.0)]))
    rows = []
    for (c, d), search in land.items():
        agent, terminal = configs[c]
        hi = search.hi
        failure = cache.get((c, d, hi)) if hi not in (None, 0.0) else cache[(c, -1, 0.0)]
        limited = [] if failure is None else (
            (["landing"] if failure["landing_rate"] < config.landing_rate - 1e-12 else [])
            + ([] if failure["all_qps_solved"] else ["qp"]))
        r = reneg[(c, d)]
        rows.append({"agent": agent_label(scenario, agent), "agent_index": agent,
                     "terminal": terminal, "direction_deg": round(math.degrees(directions[d]), 6),
                     "magnitude": search.lo, "first_failure": hi, "capped": hi is None,
                     "limited_by": "+".join(limited) or None,
                     "renegotiation": r.hi, "renegotiation_lower": r.lo})
    probe = envelope_scenario(scenario, config, agent=config.agents[0],
                              terminal=config.terminals[0], direction=0.0, magnitude=0.0, seed=0)
    evaluations = [{"agent": agent_label(scenario, configs[c][0]), "terminal": configs[c][1],
                    "direction_deg": None if d < 0 else round(math.degrees(directions[d]), 6),
                    "magnitude": a, **v} for (c, d, a), v in sorted(cache.items())]
    return {"scenario": scenario.name, "window": list(window),
            "seeds_vary": list(random_sources(probe)), "runs": runs,
            "config": {**dataclasses.asdict(config),
                       "agents": [agent_label(scenario, a) for a in config.agents]},
            "rows": rows, "evaluations": evaluations}


def _same_updates(result: Mapping[str, Any], base: Mapping[str, Any]) -> bool:
    """Whether no seed sent more theta updates than without wind."""
    return all(u <= b for u, b in zip(result["theta_updates"], base["theta_updates"],
                                      strict=True))


def configurations(data: Mapping[str, Any]) -> list[tuple[str, str]]:
    """The ``(agent, terminal)`` configurations of an envelope result, in order."""
    return list(dict.fromkeys((r["agent"], r["terminal"]) for r in data["rows"]))


def plot_envelope(data: Mapping[str, Any], path: str | Path) -> Path:
    """Polar plot: tolerated magnitude against direction, one curve per configuration.

    Dotted, the same colour: where theta starts being renegotiated. A capped direction
    (``max_magnitude`` tolerated) is drawn at ``max_magnitude`` with an open marker.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    top = float(data["config"]["max_magnitude"])
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(projection="polar")
    for j, (agent, terminal) in enumerate(configurations(data)):
        rows = sorted((r for r in data["rows"] if (r["agent"], r["terminal"]) == (agent, terminal)),
                      key=lambda r: r["direction_deg"])
        phi = np.radians([r["direction_deg"] for r in rows] + [rows[0]["direction_deg"]])
        mag = [r["magnitude"] for r in rows] + [rows[0]["magnitude"]]
        color = f"C{j}"
        style: dict[str, Any] = {"marker": "os^v"[j % 4], "linestyle": "-" if j % 2 == 0 else "--",
                 "markersize": 7 - 1.5 * (j % 2)}
        ax.plot(phi, mag, color=color, label=f"{agent}, terminal={terminal}", **style)
        capped = [r for r in rows if r["capped"]]
        if capped:
            ax.plot(np.radians([r["direction_deg"] for r in capped]), [top] * len(capped),
                    style["marker"], mfc="white", color=color)
        ren = [r["renegotiation"] if r["renegotiation"] is not None else top for r in rows]
        ax.plot(phi, [*ren, ren[0]], ":", color=color, alpha=0.8)
    ax.set_ylim(0.0, top * 1.05)
    ax.set_title(f"{data['scenario']}: largest tolerated wind (m/s$^2$) by direction\n"
                 "dotted: theta renegotiated beyond this magnitude", fontsize="medium")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.08), ncol=2, fontsize="small")
    out = Path(path)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _fmt(value: Any, capped: bool = False) -> str:
    if value is None:
        return "–"
    return f"≥ {value:.2f}" if capped else f"{value:.2f}"


def envelope_table(data: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per direction, one column per configuration (tolerated magnitude, m/s^2)."""
    configs = configurations(data)
    by = {(r["agent"], r["terminal"], r["direction_deg"]): r for r in data["rows"]}
    directions = sorted({r["direction_deg"] for r in data["rows"]})
    return [{"direction_deg": d, **{f"{a} {t}": _fmt(by[(a, t, d)]["magnitude"],
                                                     by[(a, t, d)]["capped"])
                                    for a, t in configs}} for d in directions]


def render_markdown(data: Mapping[str, Any], *, figure: str, command: str) -> str:
    """``docs/envelope.md`` from an envelope result (every figure comes from ``data``)."""
    from sim.analysis import format_table

    cfg = data["config"]
    configs = configurations(data)
    lines = [
        "# The disturbance envelope",
        "",
        "<!-- generated by `make docs-envelope` from docs/envelope/envelope.json; "
        "do not edit -->",
        "",
        "How large a constant horizontal wind does the scheme tolerate? On the "
        f"`{data['scenario']}` scenario, the file's winds are replaced by one constant "
        "acceleration on one agent over "
        f"the file's wind window ({data['window'][0]:g} s to {data['window'][1]:g} s), in "
        f"{cfg['directions']} directions; for each direction a bisection on [0, "
        f"{cfg['max_magnitude']:g}] m/s² finds the largest magnitude at which the landing rate "
        f"over {cfg['seeds']} seeds is at least {cfg['landing_rate']:.0%} and every QP of every "
        f"run is solved (no fallback step), to within {cfg['tolerance']:g} m/s².",
        "",
        f"The seeds vary a Gauss–Markov gust (σ = {cfg['gust_std']:g} m/s² per horizontal axis, "
        f"τ = {cfg['gust_tau']:g} s) added on the same agent over the same window"
        + (f", and the scenario's own random sources ({', '.join(data['seeds_vary'])})"
           if [s for s in data["seeds_vary"] if s != "gusts"] else "")
        + f". Runs: {data['runs']}"
        + (f", {cfg['duration']:g} s each at most" if cfg.get("duration") else "") + ".",
        "",
        f"![envelope]({figure})",
        "",
        "Solid: the largest tolerated magnitude (open marker: the bisection's upper end was "
        "tolerated); dotted: the magnitude above which theta is renegotiated (some seed sends "
        "more theta updates than without wind).",
        "",
        "## Summary per configuration",
        "",
    ]
    summary = []
    for a, t in configs:
        rows = [r for r in data["rows"] if (r["agent"], r["terminal"]) == (a, t)]
        mags = [r["magnitude"] for r in rows]
        worst = min(rows, key=lambda r: r["magnitude"])
        limits = sorted({r["limited_by"] for r in rows if r["limited_by"]})
        ren = [r["renegotiation"] for r in rows if r["renegotiation"] is not None]
        summary.append({"configuration": f"{a}, terminal={t}",
                        "smallest (m/s²)": f"{min(mags):.2f} at {worst['direction_deg']:g}°",
                        "median (m/s²)": f"{float(np.median(mags)):.2f}",
                        "largest (m/s²)": _fmt(max(mags), any(r["capped"] for r in rows)),
                        "limited by": ", ".join(limits) or "–",
                        "theta renegotiated from (m/s², min–max)":
                            f"{min(ren):.2f}–{max(ren):.2f}" if ren else "–"})
    lines += [format_table(summary), "", "## What it shows", "", *_observations(data), "",
              "## By direction (m/s², 0° = +x, counter-clockwise)", "",
              format_table(envelope_table(data)), "",
              "Reproduce: `" + command + "` (writes the JSON), then `make docs-envelope` "
              "(this page and the figure from the JSON).", ""]
    return "\n".join(lines)


def _observations(data: Mapping[str, Any]) -> list[str]:
    """Plain statements computed from ``data`` (so that they cannot go stale)."""
    cfg = data["config"]
    out = []
    if cfg["seeds"] * (1 - cfg["landing_rate"]) < 1:
        out.append(f"- With {cfg['seeds']} seeds a landing rate of at least "
                   f"{cfg['landing_rate']:.0%} means that every seed lands.")
    for agent in dict.fromkeys(r["agent"] for r in data["rows"]):
        rows = [r for r in data["rows"] if r["agent"] == agent]
        mags = [r["magnitude"] for r in rows]
        capped = sum(r["capped"] for r in rows)
        limits = sorted({r["limited_by"] for r in rows if r["limited_by"]})
        ren = [r["renegotiation"] for r in rows if r["renegotiation"] is not None]
        text = (f"- Wind on **{agent}**: tolerated {min(mags):.2f}–{max(mags):.2f} m/s² over "
                f"the directions and terminal modes")
        if capped:
            text += f" ({capped} of {len(rows)} reach the upper end, {cfg['max_magnitude']:g})"
        if limits:
            text += "; beyond it the runs fail by " + " / ".join(
                {"landing": "landing (rate below the threshold)",
                 "qp": "QP (a fallback step or a failed solve)"}.get(x, x) for x in limits)
        if ren:
            text += (f"; theta is renegotiated from {min(ren):.2f}–{max(ren):.2f} m/s² "
                     "(more theta updates than without wind)")
        out.append(text + ".")
        before = sum(r["renegotiation"] is not None and r["renegotiation"] <= r["magnitude"]
                     for r in rows)
        out.append(f"  In {before} of {len(rows)} cases theta is renegotiated at or below the "
                   "tolerated magnitude (the agents agree on a new theta and still land); in "
                   f"{len(rows) - before} the landing fails first.")
        terminals = list(dict.fromkeys(r["terminal"] for r in rows))
        if "none" in terminals and len(terminals) > 1:
            free = {r["direction_deg"]: r["magnitude"] for r in rows if r["terminal"] == "none"}
            for t in (t for t in terminals if t != "none"):
                diff = [free[r["direction_deg"]] - r["magnitude"] for r in rows
                        if r["terminal"] == t]
                lower = [d for d in diff if d > 0]
                out.append(f"  Terminal constraints ({t}) lower its envelope in {len(lower)} of "
                           f"{len(diff)} directions" + (f", by at most {max(lower):.2f} m/s²"
                                                        if lower else "")
                           + f" (the bracket is {cfg['tolerance']:g} m/s² wide).")
    return out
