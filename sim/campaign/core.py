"""Seeded campaigns of random scenarios.

A campaign draws ``runs`` scenarios from a seed (:func:`draw_scenario`; run ``i`` depends only
on ``(seed, i)``), runs each one through :func:`sim.campaign.runs.run_row`, which never raises,
and stores one row per run as it completes (:mod:`sim.campaign.store`). What is drawn, per run:

* the groups: their number uniform in 1..``max_groups``, each a boat with a number of
  quadcopters uniform in 1..``max_landers`` on pads 1 m apart along the boat's x axis (its deck
  ``max(1, n) x 1`` m; one lander lands on the deck's centre, the paper's case); each
  quadcopter's initial position uniform in ``quad_box`` (default x, y in [-6, 6] m, z in
  [2, 8] m), each boat's in ``boat_box`` (x, y in [-6, 6] m), all at rest; weights ``2/3`` per
  quadcopter and ``1 + n/3`` for the boat (``(1/M) sum c_i = 1`` in every group);
* with probability ``wind_probability`` a wind on one agent drawn uniformly among all of
  them, landers and platforms alike: start uniform in [0, 3] s, length uniform in
  [0.5, 2.5] s, strength uniform in [0, ``max_wind``] m/s^2 (at most ``max_platform_wind`` on a
  platform, which has less authority), horizontal direction uniform;
* network faults: ``delay_steps`` uniform in 0..``max_delay_steps``, ``loss`` uniform in
  [0, ``max_loss``], ``duplicate`` uniform in [0, ``max_duplicate``], a drawn channel seed;
* with probability ``fault_probability`` injected QP failures (:mod:`sim.faults`), one
  solve in 5 or in 10.

Scenarios are drawn lazily, as the executor asks for the next run, so a campaign of 10^6 runs
does not hold 10^6 scenarios.
"""

from __future__ import annotations

import dataclasses
import datetime
import math
import os
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, overload

import numpy as np

from ltv_mpc.errors import ConfigError, bad_value, check_fields
from ltv_mpc.models import Boat, Quadcopter
from ltv_mpc.solvers import DEFAULT_SOLVER, available_backends
from sim import results
from sim.campaign.executors import Executor, ProcessExecutor
from sim.campaign.runs import ROW_COLUMNS, Progress, RunItem, execute
from sim.campaign.store import STORE_FILE, RunStore, load_campaign, read_meta
from sim.channel import NetworkConfig
from sim.faults import FaultConfig
from sim.scenario import AgentSpec, Scenario, WindSpec, dumps

#: Columns a campaign adds to :data:`~sim.campaign.runs.ROW_COLUMNS`: what was drawn.
DRAW_COLUMNS: dict[str, str] = {
    "quad_position": "string", "boat_position": "string", "groups": "int64",
    "wind": "float64", "wind_on": "string",
    "delay_steps": "int64", "loss": "float64", "duplicate": "float64", "faults_every": "int64"}

#: Columns of a campaign's table, in order.
CAMPAIGN_COLUMNS: dict[str, str] = {**ROW_COLUMNS, **DRAW_COLUMNS}
CSV_COLUMNS = tuple(CAMPAIGN_COLUMNS)


def _box(name: str, value: Sequence[float], size: int) -> None:
    if len(value) != size or not all(math.isfinite(v) for v in value) or any(
            value[j] > value[j + 1] for j in range(0, size, 2)):
        raise bad_value(name, list(value), f"{size // 2} finite [min, max] pairs")


@dataclass(frozen=True, kw_only=True)
class CampaignConfig:
    """What a campaign draws (see the module docstring); every field is validated."""

    runs: int
    seed: int = 0
    duration: float = 20.0
    quad_box: tuple[float, ...] = (-6.0, 6.0, -6.0, 6.0, 2.0, 8.0)
    boat_box: tuple[float, ...] = (-6.0, 6.0, -6.0, 6.0)
    wind_probability: float = 0.7
    max_wind: float = 8.0
    max_delay_steps: int = 2
    max_loss: float = 0.3
    max_duplicate: float = 0.2
    fault_probability: float = 0.3
    resend: str = "none"
    solver: str = DEFAULT_SOLVER
    max_groups: int = 1
    max_landers: int = 1
    max_platform_wind: float = 1.5

    def __post_init__(self) -> None:
        check_fields(self, ("runs", "max_groups", "max_landers"), "count")
        for name, most in (("max_groups", 8), ("max_landers", 4)):
            if getattr(self, name) > most:
                raise bad_value(name, getattr(self, name), f"an integer in [1, {most}]")
        if not (math.isfinite(self.max_platform_wind) and self.max_platform_wind >= 0):
            raise bad_value("max_platform_wind", self.max_platform_wind,
                            "a non-negative acceleration (m/s^2)")
        check_fields(self, ("seed", "max_delay_steps"), "count0")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise bad_value("duration", self.duration, "a positive number of seconds")
        if not (math.isfinite(self.max_wind) and self.max_wind >= 0):
            raise bad_value("max_wind", self.max_wind, "a non-negative acceleration (m/s^2)")
        for name in ("wind_probability", "fault_probability"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise bad_value(name, getattr(self, name), "a probability in [0, 1]")
        for name in ("max_loss", "max_duplicate"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise bad_value(name, getattr(self, name), "a probability in [0, 1)")
        _box("quad_box", self.quad_box, 6)
        _box("boat_box", self.boat_box, 4)
        NetworkConfig(resend=self.resend)  # validates the name
        if not isinstance(self.solver, str) or self.solver not in available_backends():
            raise bad_value("solver", self.solver,
                            f"an installed backend: {', '.join(available_backends())}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CampaignConfig:
        """The config saved in a store's ``store.json`` (lists back to tuples)."""
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise bad_value("config", unknown[0], f"one of {', '.join(sorted(known))}")
        values: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v
                                  for k, v in data.items()}
        return cls(**values)


def draw_scenario(config: CampaignConfig, run: int) -> Scenario:
    """Scenario ``run`` of the campaign (depends only on ``config`` and ``(seed, run)``)."""
    rng = np.random.default_rng([config.seed, run])
    qb, bb = config.quad_box, config.boat_box
    landers: list[AgentSpec] = []
    boats: list[AgentSpec] = []
    for g in range(int(rng.integers(1, config.max_groups + 1))):
        n = int(rng.integers(1, config.max_landers + 1))
        for j in range(n):
            quad = (float(rng.uniform(qb[0], qb[1])), float(rng.uniform(qb[2], qb[3])),
                    float(rng.uniform(qb[4], qb[5])))
            landers.append(AgentSpec(kind=Quadcopter.kind, position=quad, weight=2 / 3,
                                     land_on=f"{Boat.kind}{g}",
                                     pad=(float(j - (n - 1) / 2), 0.0)))
        boat = (float(rng.uniform(bb[0], bb[1])), float(rng.uniform(bb[2], bb[3])), 0.0)
        boats.append(AgentSpec(kind=Boat.kind, position=boat, weight=1.0 + n / 3,
                               platform_size=(float(max(1, n)), 1.0)))
    agents = (*landers, *boats)
    winds: tuple[WindSpec, ...] = ()
    if rng.random() < config.wind_probability:
        start = round(float(rng.uniform(0.0, 3.0)), 1)
        length = round(float(rng.uniform(0.5, 2.5)), 1)
        target = int(rng.integers(len(agents)))
        most = config.max_wind if target < len(landers) else min(config.max_wind,
                                                                 config.max_platform_wind)
        strength, angle = rng.uniform(0.0, most), rng.uniform(0.0, 2 * np.pi)
        winds = (WindSpec(agent=target, start=start, stop=start + length,
                          acceleration=(float(strength * np.cos(angle)),
                                        float(strength * np.sin(angle)), 0.0)),)
    network = NetworkConfig(delay_steps=int(rng.integers(config.max_delay_steps + 1)),
                            loss=float(rng.uniform(0.0, config.max_loss)),
                            duplicate=float(rng.uniform(0.0, config.max_duplicate)),
                            seed=int(rng.integers(2**31)), resend=config.resend)
    faults = None
    if rng.random() < config.fault_probability:
        faults = FaultConfig(every=int(rng.choice([5, 10])), seed=int(rng.integers(2**31)),
                             mode=str(rng.choice(["failed", "non_finite", "max_iterations"])))
    return Scenario(name=f"run-{run:06d}", agents=agents, duration=config.duration,
                    solver=config.solver, winds=winds, network=network, faults=faults)


def campaign_scenarios(config: CampaignConfig) -> list[Scenario]:
    """The ``config.runs`` scenarios of the campaign."""
    return [draw_scenario(config, i) for i in range(config.runs)]


def draw_columns(s: Scenario) -> dict[str, Any]:
    """The :data:`DRAW_COLUMNS` of a drawn scenario."""
    wind = max((float(np.linalg.norm(w.acceleration)) for w in s.winds), default=0.0)
    roles = [a.vehicle.role for a in s.agents]

    def positions(role: str, axes: int) -> str:
        return "; ".join(" ".join(f"{v:.3f}" for v in a.position[:axes])
                         for a, r in zip(s.agents, roles, strict=True) if r == role)

    return {"quad_position": positions("lander", 3), "boat_position": positions("platform", 2),
            "groups": len(s.groups), "wind": round(wind, 3),
            "wind_on": s.names[s.winds[0].agent] if s.winds else None,
            "delay_steps": s.network.delay_steps,
            "loss": round(s.network.loss, 4), "duplicate": round(s.network.duplicate, 4),
            "faults_every": None if s.faults is None else s.faults.every}


class CampaignItems(Sequence[RunItem]):
    """The runs ``indices`` of a campaign, each drawn when it is asked for."""

    def __init__(self, config: CampaignConfig, indices: Sequence[int], *,
                 save_trajectories: bool = False) -> None:
        self.config, self.indices, self.save_trajectories = config, indices, save_trajectories

    def __len__(self) -> int:
        return len(self.indices)

    @overload
    def __getitem__(self, i: int) -> RunItem: ...

    @overload
    def __getitem__(self, i: slice) -> Sequence[RunItem]: ...

    def __getitem__(self, i: int | slice) -> RunItem | Sequence[RunItem]:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        run = self.indices[i]
        s = draw_scenario(self.config, run)
        return RunItem(run=run, seed=self.config.seed, scenario=s, columns=draw_columns(s),
                       save_trajectories=self.save_trajectories)

    def __iter__(self) -> Iterator[RunItem]:
        return (self[i] for i in range(len(self)))


@dataclass(frozen=True)
class CampaignResult:
    """Rows (sorted by run), summary and output folder of a campaign."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    out_dir: Path | None
    recomputed: int = 0
    #: Damaged parts the resume set aside (``rows/.damaged-part-NNNNNN.parquet``), whose runs
    #: it computed again.
    set_aside: tuple[Path, ...] = ()


def _reason_kind(reason: str) -> str:
    return reason.split(" (")[0].split(":")[0] if reason.startswith("error") else \
        reason.split(" (")[0]


def _none(value: Any) -> Any:
    return None if isinstance(value, float) and math.isnan(value) else value


def records(frame: Any) -> list[dict[str, Any]]:
    """The rows of a table as dicts, missing values as ``None`` and integers as ``int``."""
    rows = []
    for r in frame.to_dict("records"):
        row = {k: _none(v.item() if isinstance(v, np.generic) else v) for k, v in r.items()}
        for k, kind in CAMPAIGN_COLUMNS.items():
            if kind == "int64" and isinstance(row.get(k), float):
                row[k] = int(row[k])
        rows.append(row)
    return rows


def throughput(rows: Sequence[dict[str, Any]], wall_s: float) -> dict[str, Any]:
    """Runs per second and per-run overhead of the runs of one session.

    ``steady_*`` leave out each worker's first run (its start: imports, numba compilation) and
    the time until every worker had finished one. ``overhead_in_worker`` is
    ``sum(elapsed_s - steps_s) / sum(steps_s)`` over those runs (what a run costs in its worker
    beyond its sampling steps: building the controllers, the summary, the row);
    ``overhead_campaign`` is ``(steady wall time x workers - sum(steps_s)) / sum(steps_s)``
    (everything else too: scheduling, transport, storing).
    """
    timed = [r for r in rows if r.get("finished_at") is not None]
    out: dict[str, Any] = {"runs": len(rows), "wall_s": round(wall_s, 3),
                           "runs_per_s": len(rows) / wall_s if wall_s > 0 else None}
    by_worker: dict[str, list[dict[str, Any]]] = {}
    for r in sorted(timed, key=lambda r: r["finished_at"]):
        by_worker.setdefault(str(r["worker"]), []).append(r)
    out["workers"] = len(by_worker)
    if not by_worker or any(len(v) < 2 for v in by_worker.values()):
        return out
    t_warm = max(v[0]["finished_at"] for v in by_worker.values())
    steady = [r for r in timed if r["finished_at"] > t_warm]
    span = max(r["finished_at"] for r in timed) - t_warm
    steps = sum(r["steps_s"] or 0.0 for r in steady)
    elapsed = sum(r["elapsed_s"] or 0.0 for r in steady)
    if not steady or span <= 0 or steps <= 0:
        return out
    out.update(steady_runs=len(steady), steady_wall_s=round(span, 3),
               steady_runs_per_s=len(steady) / span,
               mean_run_s=elapsed / len(steady), mean_steps_s=steps / len(steady),
               mean_mpc_s=sum(r["mpc_s"] or 0.0 for r in steady) / len(steady),
               overhead_in_worker=(elapsed - steps) / steps,
               overhead_campaign=(span * len(by_worker) - steps) / steps)
    return out


def campaign_summary(config: CampaignConfig, rows: Sequence[dict[str, Any]], *,
                     complete: bool, elapsed_s: float, executor: str,
                     session: Sequence[dict[str, Any]] = (), recomputed: int = 0
                     ) -> dict[str, Any]:
    """Counts over the rows: landed, rendezvous, errors, reasons, fallbacks, messages."""
    n = len(rows)
    reasons = Counter(_reason_kind(r["reason"]) for r in rows if r["reason"])
    landed = sum(bool(r["landed"]) for r in rows)
    return {
        "complete": complete, "runs_planned": config.runs, "runs_done": n,
        "runs_this_session": len(session), "runs_recomputed": recomputed,
        "landed": landed, "landing_rate": landed / n if n else None,
        "landers": sum(r.get("landers") or 0 for r in rows),
        "landers_landed": sum(r.get("landers_landed") or 0 for r in rows),
        "touchdowns_off_platform": sum(r.get("touchdowns_off_platform") or 0 for r in rows),
        "hard_landings": sum(r.get("hard_landings") or 0 for r in rows),
        "landers_airborne": sum(r.get("airborne") or 0 for r in rows),
        "airborne_reasons": dict(Counter(str(r.get("airborne_reason")) for r in rows
                                         if r.get("airborne_reason")).most_common()),
        "rendezvous": sum(bool(r["rendezvous"]) for r in rows),
        "errors": sum(str(r["reason"]).startswith("error") for r in rows),
        "failure_reasons": dict(reasons.most_common()),
        "fallback_steps": sum(r["fallback_steps"] or 0 for r in rows),
        "warm_start_resets": sum(r["warm_start_resets"] or 0 for r in rows),
        "violation_steps": sum(r["violation_steps"] or 0 for r in rows),
        "messages_mean": float(np.mean([r["messages_sent"] or 0 for r in rows])) if n else None,
        "elapsed_s": round(elapsed_s, 2), "executor": executor,
        "throughput": throughput(session, elapsed_s),
        "config": dataclasses.asdict(config),
    }


def default_campaign_dir(seed: int) -> Path:
    """``runs/campaign-<seed>-<timestamp>/``."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"campaign-{seed}-{stamp}"


def resume_config(out_dir: str | Path) -> CampaignConfig:
    """The config of the campaign stored in ``out_dir``.

    Raises
    ------
    FileNotFoundError
        If there is no store.
    ConfigError
        If the store holds something other than a campaign, or its ``store.json`` is damaged
        (the message names it).
    """
    meta = read_meta(out_dir)
    if meta.get("kind") != "campaign":
        raise ConfigError(f"resume: {str(out_dir)!r} holds a {meta.get('kind')!r}, "
                          "expected a campaign")
    try:
        return CampaignConfig.from_dict(meta["config"])
    except (ConfigError, TypeError) as exc:  # a store.json edited or damaged
        raise ConfigError(f"{Path(out_dir) / STORE_FILE}: config.{exc}") from None


def run_campaign(config: CampaignConfig, *, out_dir: str | Path | None = None,
                 executor: Executor | None = None,
                 progress: bool | Progress = False, resume: bool = False,
                 save_trajectories: bool = False) -> CampaignResult:
    """Run a campaign (or its missing runs); never raises on a failing run.

    Parameters
    ----------
    config
        What to draw.
    out_dir
        The store folder (:mod:`sim.campaign.store`); ``None`` keeps the rows in memory only.
        Besides the store: ``scenarios/run-NNNNNN.toml`` for every run that did not land (to
        reproduce it with ``ltv-mpc simulate``), ``summary.json`` (``"complete": false`` until
        the campaign finishes, also when it is interrupted) and ``campaign.csv`` (the table,
        at the end).
    executor
        Where the runs go (default a :class:`~sim.campaign.executors.ProcessExecutor`, closed
        at the end; an executor passed in is left open).
    progress
        ``True`` for a tqdm bar on stderr, or a ``progress(done, total)`` callback.
    resume
        Add only the runs missing from the store in ``out_dir`` (its config must equal
        ``config``).
    save_trajectories
        Also store each run's arrays (``trajectories/run-NNNNNN.npz``).
    """
    out = Path(out_dir) if out_dir is not None else None
    store, done = _open_store(out, config, resume)
    todo = [i for i in range(config.runs) if i not in done]
    items = CampaignItems(config, todo, save_trajectories=save_trajectories)
    session: list[dict[str, Any]] = []
    memory: list[dict[str, Any]] = []

    def on_row(row: dict[str, Any], arrays: dict[str, np.ndarray] | None) -> None:
        session.append(row)
        if store is None:
            memory.append(row)
            return
        store.write(row)
        if arrays is not None:
            store.save_trajectories(row["run"], arrays)
        if not row["landed"]:
            (out / "scenarios").mkdir(exist_ok=True)  # type: ignore[operator]
            path = out / "scenarios" / f"run-{row['run']:06d}.toml"  # type: ignore[operator]
            path.write_text(dumps(draw_scenario(config, row["run"])), encoding="utf-8")

    own = executor is None
    executor = executor if executor is not None else ProcessExecutor()
    callback, close_bar = _progress(progress, config.runs, len(done))
    name = getattr(executor, "name", type(executor).__name__)
    t0 = time.perf_counter()
    complete = False
    try:
        execute(items, executor, on_row=on_row, progress=callback, done_before=len(done),
                total=config.runs)
        complete = True
    finally:
        close_bar()
        if own:
            getattr(executor, "close", lambda: None)()
        if store is not None:
            store.close()
        rows = (records(load_campaign(out)) if out is not None
                else sorted(memory, key=lambda r: r["run"]))
        summary = campaign_summary(config, rows, complete=complete and len(rows) == config.runs,
                                   elapsed_s=time.perf_counter() - t0, executor=name,
                                   session=session, recomputed=len(session) if resume else 0)
        if out is not None:
            results.write_summary(out / "summary.json", summary)
            if summary["complete"]:
                _write_csv(out / "campaign.csv", out)
    return CampaignResult(rows=rows, summary=summary, out_dir=out,
                          recomputed=len(session) if resume else 0,
                          set_aside=tuple(store.set_aside) if store is not None else ())


def _open_store(out: Path | None, config: CampaignConfig,
                resume: bool) -> tuple[RunStore | None, dict[int, int]]:
    if out is None:
        if resume:
            raise bad_value("resume", True, "an output folder to resume")
        return None, {}
    columns = CAMPAIGN_COLUMNS
    if resume:
        stored = resume_config(out)
        if stored != config:
            raise ConfigError(f"resume: the campaign in {str(out)!r} was drawn with another "
                              "config; resume it with --resume DIR alone")
        store = RunStore.open(out)
        done = store.done()
        wrong = sorted(r for r, s in done.items() if s != config.seed)
        if wrong:
            raise ConfigError(f"resume: run {wrong[0]} in {str(out)!r} has seed "
                              f"{done[wrong[0]]}, expected {config.seed}")
        return store, done
    store = RunStore.create(out, kind="campaign", config=dataclasses.asdict(config),
                            columns=columns, planned=config.runs)
    results.write_summary(out / "summary.json", {"complete": False, "runs_done": 0,
                                                 "config": dataclasses.asdict(config)})
    return store, {}


def _progress(progress: bool | Progress, total: int,
              initial: int) -> tuple[Progress | None, Callable[[], None]]:
    if progress is False:
        return None, lambda: None
    if progress is True:
        from sim.campaign.runs import tqdm_progress

        return tqdm_progress("campaign", total, initial)
    return progress, lambda: None


def _write_csv(path: Path, out: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    load_campaign(out).to_csv(tmp, index=False)
    os.replace(tmp, path)
