"""Seeded campaigns of random scenarios, loss sweeps, and the executors that run them.

A campaign draws ``runs`` scenarios from a seed (:func:`campaign_scenarios`; run ``i`` depends
only on ``(seed, i)``), runs each one through :func:`run_row`, which never raises, and writes
one CSV row per run plus a summary (:func:`run_campaign`). What is drawn, per run:

* the quadcopter's initial position uniformly in ``quad_box`` (default x, y in [-6, 6] m,
  z in [2, 8] m), the boat's in ``boat_box`` (x, y in [-6, 6] m), both at rest;
* with probability ``wind_probability`` a wind on the quadcopter: start uniform in [0, 3] s,
  length uniform in [0.5, 2.5] s, strength uniform in [0, ``max_wind``] m/s^2, horizontal
  direction uniform;
* network faults: ``delay_steps`` uniform in 0..``max_delay_steps``, ``loss`` uniform in
  [0, ``max_loss``], ``duplicate`` uniform in [0, ``max_duplicate``], the run's seed;
* with probability ``fault_probability`` injected QP failures (:mod:`sim.faults`), one
  solve in 5 or in 10.

The work goes through an :class:`Executor` (``map_unordered(fn, items)`` yielding
``(index, result)``): :class:`SerialExecutor` in-process, :class:`ProcessExecutor` on a
:class:`concurrent.futures.ProcessPoolExecutor` (2 workers by default), and any other engine
with the same method later. Scenarios travel to worker processes by pickling (between our own
processes only; scenario files themselves are TOML data).
"""

from __future__ import annotations

import csv
import dataclasses
import datetime
import math
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Protocol

import numpy as np

from ltv_mpc.errors import bad_value, check_fields
from sim import results
from sim.channel import NetworkConfig
from sim.faults import FaultConfig
from sim.scenario import AgentSpec, Scenario, WindSpec, dumps

#: Columns of ``campaign.csv``, in order.
CSV_COLUMNS = ("run", "seed", "landed", "reason", "rendezvous", "rendezvous_time",
               "touchdown_time", "landing_offset_xy", "steps", "messages_sent", "theta_updates",
               "messages_lost", "fallback_steps", "warm_start_resets", "violation_steps",
               "max_constraint_violation", "terminal_violated_steps", "theta_disagreement_max",
               "disagreement_steps", "quad_position", "boat_position", "wind", "delay_steps",
               "loss", "duplicate", "faults_every", "complete", "elapsed_s")

#: A constraint is counted as violated above this amount (its units: m/s, rad, ...).
VIOLATION_TOLERANCE = 1e-3


# -- executors -------------------------------------------------------------------------------

class Executor(Protocol):
    """Runs ``fn`` on every item and yields ``(index, result)`` as results complete.

    A result that could not be obtained (a crashed worker) is yielded as the exception.
    """

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]: ...


class SerialExecutor:
    """Runs the items one after the other in this process."""

    name = "serial"

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(i, fn(items[i]))`` in order."""
        for i, item in enumerate(items):
            try:
                yield i, fn(item)
            except Exception as exc:  # noqa: BLE001 -- the contract: report, don't raise
                yield i, exc


class ProcessExecutor:
    """Runs the items on a process pool.

    Parameters
    ----------
    max_workers
        Worker processes (default 2, the cores of the reference machine).
    """

    def __init__(self, max_workers: int = 2) -> None:
        if isinstance(max_workers, bool) or not isinstance(max_workers, int) or max_workers < 1:
            raise bad_value("workers", max_workers, "an integer >= 1")
        self.max_workers = max_workers
        self.name = f"processes({max_workers})"

    def map_unordered(self, fn: Callable[[Any], Any],
                      items: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(i, fn(items[i]))`` as the workers finish; pending work is cancelled on exit."""
        pool = ProcessPoolExecutor(max_workers=self.max_workers)
        try:
            futures: dict[Future[Any], int] = {pool.submit(fn, item): i
                                               for i, item in enumerate(items)}
            pending = set(futures)
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    try:
                        yield futures[future], future.result()
                    except Exception as exc:  # noqa: BLE001 -- a dead worker is reported as its result
                        yield futures[future], exc
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


def make_executor(workers: int) -> Executor:
    """:class:`SerialExecutor` for one worker, :class:`ProcessExecutor` otherwise."""
    return SerialExecutor() if workers == 1 else ProcessExecutor(workers)


# -- the campaign ----------------------------------------------------------------------------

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
    solver: str = "osqp"

    def __post_init__(self) -> None:
        check_fields(self, ("runs",), "count")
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


def draw_scenario(config: CampaignConfig, run: int) -> Scenario:
    """Scenario ``run`` of the campaign (depends only on ``config`` and ``(seed, run)``)."""
    rng = np.random.default_rng([config.seed, run])
    qb, bb = config.quad_box, config.boat_box
    quad = (float(rng.uniform(qb[0], qb[1])), float(rng.uniform(qb[2], qb[3])),
            float(rng.uniform(qb[4], qb[5])))
    boat = (float(rng.uniform(bb[0], bb[1])), float(rng.uniform(bb[2], bb[3])), 0.0)
    winds: tuple[WindSpec, ...] = ()
    if rng.random() < config.wind_probability:
        start = round(float(rng.uniform(0.0, 3.0)), 1)
        length = round(float(rng.uniform(0.5, 2.5)), 1)
        strength, angle = rng.uniform(0.0, config.max_wind), rng.uniform(0.0, 2 * np.pi)
        winds = (WindSpec(agent=0, start=start, stop=start + length,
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
    agents = (AgentSpec(kind="quadcopter", position=quad, weight=2 / 3),
              AgentSpec(kind="boat", position=boat, weight=4 / 3))
    return Scenario(name=f"run-{run:04d}", agents=agents, duration=config.duration,
                    solver=config.solver, winds=winds, network=network, faults=faults)


def campaign_scenarios(config: CampaignConfig) -> list[Scenario]:
    """The ``config.runs`` scenarios of the campaign."""
    return [draw_scenario(config, i) for i in range(config.runs)]


def violation_steps(arrays: dict[str, np.ndarray],
                    tolerance: float = VIOLATION_TOLERANCE) -> int:
    """Steps at which an agent's state or input left its constraints by more than ``tolerance``."""
    from sim.agent import make_model
    from sim.runner import constraint_violation

    count = 0
    kinds = [str(k) for k in arrays["kinds"]]
    models = [make_model(k) for k in kinds]
    steps = len(arrays["t"]) - 1
    for k in range(steps):
        worst = max(constraint_violation(m, arrays[f"agent{i}_x"][k:k + 1],
                                         arrays[f"agent{i}_u"][k:k + 1])
                    for i, m in enumerate(models))
        count += worst > tolerance
    return count


def _scenario_columns(s: Scenario) -> dict[str, Any]:
    wind = max((float(np.linalg.norm(w.acceleration)) for w in s.winds), default=0.0)
    return {"quad_position": " ".join(f"{v:.3f}" for v in s.agents[0].position),
            "boat_position": " ".join(f"{v:.3f}" for v in s.agents[1].position[:2]),
            "wind": round(wind, 3), "delay_steps": s.network.delay_steps,
            "loss": round(s.network.loss, 4), "duplicate": round(s.network.duplicate, 4),
            "faults_every": None if s.faults is None else s.faults.every}


def run_row(item: tuple[int, int, Scenario]) -> dict[str, Any]:
    """Run one scenario and return its CSV row; never raises (an error becomes the reason)."""
    from sim.runner import run_scenario

    run, seed, scenario = item
    row: dict[str, Any] = {c: None for c in CSV_COLUMNS}
    row.update(run=run, seed=seed, **_scenario_columns(scenario))
    t0 = time.perf_counter()
    try:
        result = run_scenario(scenario)
    except Exception as exc:  # noqa: BLE001 -- a campaign records errors, never raises
        row.update(landed=False, complete=False, reason=f"error: {type(exc).__name__}: {exc}")
    else:
        s = result.summary
        row.update({k: s.get(k) for k in CSV_COLUMNS if k in s})
        row["reason"] = s["failure_reason"]
        row["violation_steps"] = violation_steps(result.arrays)
    row["elapsed_s"] = round(time.perf_counter() - t0, 3)
    return row


@dataclass(frozen=True)
class CampaignResult:
    """Rows (sorted by run), summary and output folder of a campaign."""

    rows: list[dict[str, Any]]
    summary: dict[str, Any]
    out_dir: Path | None


def _reason_kind(reason: str) -> str:
    return reason.split(" (")[0].split(":")[0] if reason.startswith("error") else \
        reason.split(" (")[0]


def campaign_summary(config: CampaignConfig, rows: Sequence[dict[str, Any]], *,
                     complete: bool, elapsed_s: float, executor: str) -> dict[str, Any]:
    """Counts over the rows: landed, rendezvous, errors, reasons, fallbacks, messages."""
    n = len(rows)
    reasons = Counter(_reason_kind(r["reason"]) for r in rows if r["reason"])
    return {
        "complete": complete, "runs_planned": config.runs, "runs_done": n,
        "landed": sum(bool(r["landed"]) for r in rows),
        "landing_rate": sum(bool(r["landed"]) for r in rows) / n if n else None,
        "rendezvous": sum(bool(r["rendezvous"]) for r in rows),
        "errors": sum(str(r["reason"]).startswith("error") for r in rows),
        "failure_reasons": dict(reasons.most_common()),
        "fallback_steps": sum(r["fallback_steps"] or 0 for r in rows),
        "warm_start_resets": sum(r["warm_start_resets"] or 0 for r in rows),
        "violation_steps": sum(r["violation_steps"] or 0 for r in rows),
        "messages_mean": float(np.mean([r["messages_sent"] or 0 for r in rows])) if n else None,
        "elapsed_s": round(elapsed_s, 2), "executor": executor,
        "config": dataclasses.asdict(config),
    }


class _CsvWriter:
    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: IO[str] = path.open("w", encoding="utf-8", newline="")
        self._csv = csv.DictWriter(self._file, fieldnames=CSV_COLUMNS)
        self._csv.writeheader()
        self._file.flush()

    def write(self, row: dict[str, Any]) -> None:
        self._csv.writerow(row)
        self._file.flush()

    def close(self) -> None:
        self._file.close()


def default_campaign_dir(seed: int) -> Path:
    """``runs/campaign-<seed>-<timestamp>/``."""
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"campaign-{seed}-{stamp}"


#: The files :func:`run_campaign` writes in its folder (and the glob of its scenario files).
CAMPAIGN_FILES = ("campaign.csv", "campaign.csv.tmp", "summary.json", ".summary.json.tmp")
CAMPAIGN_GLOBS = ("scenarios/run-*.toml",)

#: ``on_row(done, total, row)``: called as each run of a campaign or sweep completes.
OnRow = Callable[[int, int, dict[str, Any]], None]


def run_campaign(config: CampaignConfig, *, out_dir: str | Path | None = None,
                 executor: Executor | None = None, progress: bool = False,
                 on_row: OnRow | None = None) -> CampaignResult:
    """Run a campaign; never raises on a failing run.

    Files in ``out_dir`` (none when ``None``): ``scenarios/run-NNNN.toml`` (each run, to
    reproduce it with ``ltv-mpc simulate``), ``campaign.csv`` (a row appended and flushed as
    each run completes, sorted by run at the end) and ``summary.json`` (``"complete": false``
    until the campaign finishes, also when it is interrupted). ``progress`` shows a tqdm bar
    on a terminal; ``on_row(done, total, row)`` is called as each run completes.
    """
    executor = executor if executor is not None else ProcessExecutor()
    scenarios = campaign_scenarios(config)
    items = [(i, config.seed, s) for i, s in enumerate(scenarios)]
    out = Path(out_dir) if out_dir is not None else None
    writer = _open_outputs(out, config, scenarios)
    rows: list[dict[str, Any]] = []
    bar = _progress_bar(len(items), "campaign") if progress else None
    name = getattr(executor, "name", type(executor).__name__)
    t0 = time.perf_counter()
    complete = False
    try:
        for i, result in executor.map_unordered(run_row, items):
            row = result if isinstance(result, dict) else _error_row(items[i], result)
            rows.append(row)
            if writer is not None:
                writer.write(row)
            if bar is not None:
                bar.update(1)
            if on_row is not None:
                on_row(len(rows), len(items), row)
        complete = True
    finally:
        if bar is not None:
            bar.close()
        if writer is not None:
            writer.close()
        rows.sort(key=lambda r: r["run"])
        summary = campaign_summary(config, rows, complete=complete,
                                   elapsed_s=time.perf_counter() - t0, executor=name)
        if out is not None:
            _write_sorted(out / "campaign.csv", rows)
            results.write_summary(out / "summary.json", summary)
    return CampaignResult(rows=rows, summary=summary, out_dir=out)


def _open_outputs(out: Path | None, config: CampaignConfig,
                  scenarios: Sequence[Scenario]) -> _CsvWriter | None:
    if out is None:
        return None
    (out / "scenarios").mkdir(parents=True, exist_ok=True)
    for s in scenarios:
        (out / "scenarios" / f"{s.name}.toml").write_text(dumps(s), encoding="utf-8")
    results.write_summary(out / "summary.json", {"complete": False, "runs_done": 0,
                                                 "config": dataclasses.asdict(config)})
    return _CsvWriter(out / "campaign.csv")


def _error_row(item: tuple[int, int, Scenario], exc: BaseException) -> dict[str, Any]:
    row: dict[str, Any] = {c: None for c in CSV_COLUMNS}
    row.update(run=item[0], seed=item[1], landed=False, complete=False,
               reason=f"error: worker: {type(exc).__name__}: {exc}", **_scenario_columns(item[2]))
    return row


def _write_sorted(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", encoding="utf-8", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def _progress_bar(total: int, name: str) -> Any:
    if not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is optional
        return None
    return tqdm(total=total, desc=name, unit="run", file=sys.stderr)


# -- loss sweep --------------------------------------------------------------------------------

#: Columns of a loss-sweep row.
SWEEP_COLUMNS = ("loss", "resend", "seed", "landed", "rendezvous", "messages_sent",
                 "messages_resent", "messages_acks", "theta_disagreement_max",
                 "disagreement_steps", "theta_disagreement_final", "reason")


def _sweep_row(item: tuple[float, str, int, Scenario]) -> dict[str, Any]:
    from sim.runner import run_scenario

    loss, resend, seed, scenario = item
    row: dict[str, Any] = {"loss": loss, "resend": resend, "seed": seed}
    try:
        s = run_scenario(scenario).summary
    except Exception as exc:  # noqa: BLE001 -- a sweep records errors, never raises
        row.update(landed=False, rendezvous=False, reason=f"error: {type(exc).__name__}: {exc}")
        return row
    row.update({k: s.get(k) for k in SWEEP_COLUMNS if k in s})
    row["reason"] = s["failure_reason"]
    return row


def loss_sweep(scenario: Scenario, losses: Iterable[float], seeds: Iterable[int], *,
               resends: Sequence[str] = ("none", "ack"), resend_after: int = 3,
               executor: Executor | None = None,
               on_row: OnRow | None = None) -> list[dict[str, Any]]:
    """Run ``scenario`` for every loss probability, network seed and agreement mechanism.

    Returns one row per run (:data:`SWEEP_COLUMNS`), sorted by loss, mechanism and seed;
    aggregate them with :func:`sweep_table`. ``on_row(done, total, row)`` is called as each
    run completes.
    """
    items = [(float(loss), resend, int(seed), scenario.replace(
        network=dataclasses.replace(scenario.network, loss=float(loss), seed=int(seed),
                                    resend=resend, resend_after=resend_after)))
             for loss in losses for resend in resends for seed in seeds]
    executor = executor if executor is not None else ProcessExecutor()
    rows: list[dict[str, Any]] = []
    for i, r in executor.map_unordered(_sweep_row, items):
        rows.append(r if isinstance(r, dict) else {"loss": items[i][0], "resend": items[i][1],
                                                   "seed": items[i][2], "landed": False,
                                                   "rendezvous": False,
                                                   "reason": f"error: {r}"})
        if on_row is not None:
            on_row(len(rows), len(items), rows[-1])
    return sorted(rows, key=lambda r: (r["loss"], r["resend"], r["seed"]))


def sweep_table(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (loss, mechanism): runs, how many landed and reached rendezvous (counts, out of
    ``runs``), mean messages and disagreement (m)."""
    groups: dict[tuple[float, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["loss"], r["resend"]), []).append(r)

    def mean(values: list[Any]) -> float:
        v = [float(x) for x in values if x is not None]
        return float(np.mean(v)) if v else float("nan")

    return [{"loss": loss, "resend": resend, "runs": len(g),
             "landed": sum(bool(r["landed"]) for r in g),
             "rendezvous": sum(bool(r["rendezvous"]) for r in g),
             "messages": mean([r.get("messages_sent") for r in g]),
             "disagreement_max_m": mean([r.get("theta_disagreement_max") for r in g]),
             "disagreement_steps": mean([r.get("disagreement_steps") for r in g]),
             "disagreement_final_m": mean([r.get("theta_disagreement_final") for r in g])}
            for (loss, resend), g in sorted(groups.items())]
