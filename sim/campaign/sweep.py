"""Parameter sweeps: a grid of scenarios derived from one file, times seeds.

A parameter is a dotted path into the scenario and a list of values (:func:`parse_param`):

* a top-level field: ``epsilon``, ``eta``, ``terminal``, ``duration``, ``mode``, ...;
* a field of a table: ``network.loss``, ``network.resend``, ``faults.every``;
* a field of an array of tables, for every entry (``wind.acceleration``, ``gust.std``) or for
  one (``wind[0].stop``, ``agent[1].weight``).

A number given for a vector field (``wind.acceleration=0:12:1``) is its magnitude: the vector
keeps its direction and gets that norm. Values are written ``start:stop:step`` (``stop``
included) or as a comma-separated list (``0.05,0.1,0.2``, ``ellipsoid,none``).

Every point of the grid is derived and validated before anything runs, so a bad path or value
is one :class:`~ltv_mpc.errors.ConfigError` naming the parameter.

Seeds: seed ``s`` adds ``s`` to every seed of the scenario: the network's (it draws losses and
duplicates), each ``[[gust]]``'s (the Gauss-Markov gust sequence) and the injected faults'
(which solve fails). A scenario with none of them (perfect network, no gusts, no faults) gives
the same run for every seed: :func:`random_sources` says which sources a scenario has.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ltv_mpc.errors import ConfigError, bad_value
from sim import results
from sim.campaign.executors import Executor, ProcessExecutor
from sim.campaign.runs import ROW_COLUMNS, Progress, RunItem, execute, tqdm_progress
from sim.campaign.store import RunStore, load_campaign, read_meta
from sim.scenario import Scenario, dumps, loads

#: Array-of-tables names as written in a scenario file, and their Scenario fields.
TABLE_FIELDS = {"agent": "agents", "wind": "winds", "gust": "gusts"}

_SEGMENT = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)(?:\[(\d+)\])?")


@dataclass(frozen=True, kw_only=True)
class SweepParam:
    """A swept parameter: its path in the scenario and its values."""

    path: str
    values: tuple[Any, ...]

    def __post_init__(self) -> None:
        if not self.values:
            raise bad_value(f"--param {self.path}", list(self.values), "at least one value")
        for segment in self.path.split("."):
            if not _SEGMENT.fullmatch(segment):
                raise bad_value("--param", self.path, "a dotted path like network.loss or "
                                "wind[0].acceleration")


def _number(text: str) -> float | int | None:
    try:
        value = float(text)
    except ValueError:
        return None
    if not math.isfinite(value):
        return None
    return int(value) if re.fullmatch(r"[+-]?\d+", text.strip()) else value


def parse_values(path: str, spec: str) -> tuple[Any, ...]:
    """The values of ``start:stop:step`` (``stop`` included) or of a comma-separated list."""
    if ":" in spec:
        parts = [_number(p) for p in spec.split(":")]
        if len(parts) != 3 or any(p is None for p in parts) or not parts[2] or \
                float(parts[2]) <= 0 or float(parts[1]) < float(parts[0]):  # type: ignore[arg-type]
            raise bad_value(f"--param {path}", spec, "start:stop:step with step > 0 and "
                            "stop >= start")
        start, stop, step = (float(p) for p in parts)  # type: ignore[arg-type]
        count = math.floor((stop - start) / step + 1e-9) + 1
        if count > 100_000:
            raise bad_value(f"--param {path}", spec, "at most 100000 values")
        values = [round(start + k * step, 12) for k in range(count)]
        if all(isinstance(p, int) for p in parts):
            return tuple(int(v) for v in values)
        return tuple(values)
    items = [v.strip() for v in spec.split(",")]
    if not all(items):
        raise bad_value(f"--param {path}", spec, "comma-separated values")
    numbers = [_number(v) for v in items]
    return tuple(n if n is not None else v for n, v in zip(numbers, items, strict=True))


def parse_param(text: str) -> SweepParam:
    """``PATH=VALUES`` (see the module docstring)."""
    path, sep, spec = text.partition("=")
    if not sep or not path.strip() or not spec.strip():
        raise bad_value("--param", text, "PATH=VALUES, e.g. epsilon=0.05,0.1 or "
                        "wind.acceleration=0:12:1")
    path = path.strip()
    return SweepParam(path=path, values=parse_values(path, spec.strip()))


def _leaf(path: str, current: Any, value: Any) -> Any:
    """``value`` converted to the type of the field's ``current`` value."""
    if current is None:
        raise ConfigError(f"--param {path}: not set in the scenario, so there is nothing to "
                          "sweep (set it in the file first)")
    if isinstance(current, bool):
        if str(value).lower() not in ("true", "false", "1", "0"):
            raise bad_value(f"--param {path}", value, "true or false")
        return str(value).lower() in ("true", "1")
    if isinstance(current, tuple):
        if not isinstance(value, int | float):
            raise bad_value(f"--param {path}", value, "a number (the vector's magnitude)")
        vec = np.asarray(current, dtype=float)
        norm = float(np.linalg.norm(vec))
        if norm == 0.0:
            if value == 0:
                return current
            raise ConfigError(f"--param {path}: the vector is zero in the scenario, so a "
                              "magnitude has no direction")
        return tuple(float(v) for v in vec * (float(value) / norm))
    if isinstance(current, int):
        if not (isinstance(value, int) or (isinstance(value, float) and value.is_integer())):
            raise bad_value(f"--param {path}", value, "an integer")
        return int(value)
    if isinstance(current, float):
        if not isinstance(value, int | float):
            raise bad_value(f"--param {path}", value, "a number")
        return float(value)
    if isinstance(current, str):
        return str(value)
    raise ConfigError(f"--param {path}: a table, expected a field of it "
                      f"({', '.join(f.name for f in dataclasses.fields(current))})")


def _set(obj: Any, segments: list[tuple[str, int | None]], path: str, value: Any) -> Any:
    (name, index), rest = segments[0], segments[1:]
    field_name = TABLE_FIELDS.get(name, name) if isinstance(obj, Scenario) else name
    fields = {f.name for f in dataclasses.fields(obj) if f.init}
    if field_name not in fields:
        shown = sorted({next((k for k, v in TABLE_FIELDS.items() if v == f), f) for f in fields}
                       ) if isinstance(obj, Scenario) else sorted(fields)
        raise ConfigError(f"--param {path}: unknown field {name!r}, expected one of "
                          f"{', '.join(shown)}")
    current = getattr(obj, field_name)
    is_table = isinstance(current, tuple) and current and dataclasses.is_dataclass(current[0])
    if index is not None and not is_table:
        raise ConfigError(f"--param {path}: {name!r} is not an array of tables, expected no "
                          "[index]")
    if is_table:
        if index is not None and index >= len(current):
            raise ConfigError(f"--param {path}: the scenario has {len(current)} [[{name}]] "
                              f"tables, expected an index below {len(current)}")
        if not rest:
            raise ConfigError(f"--param {path}: a table, expected a field of it")
        new = tuple(_set(e, rest, path, value) if index is None or j == index else e
                    for j, e in enumerate(current))
    elif isinstance(current, tuple) and not current and name in TABLE_FIELDS:
        raise ConfigError(f"--param {path}: the scenario has no [[{name}]] table")
    elif rest:
        if current is None or not dataclasses.is_dataclass(current):
            raise ConfigError(f"--param {path}: {name!r} has no fields"
                              + (" (not set in the scenario)" if current is None else ""))
        new = _set(current, rest, path, value)
    else:
        new = _leaf(path, current, value)
    return dataclasses.replace(obj, **{field_name: new})


def apply_param(scenario: Scenario, path: str, value: Any) -> Scenario:
    """A copy of ``scenario`` with the field at ``path`` set to ``value`` (validated).

    Raises
    ------
    ConfigError
        On an unknown path, a value of the wrong kind, or a derived scenario that is invalid.
    """
    segments = []
    for text in path.split("."):
        match = _SEGMENT.fullmatch(text)
        if match is None:
            raise bad_value("--param", path, "a dotted path like network.loss")
        segments.append((match.group(1), int(match.group(2)) if match.group(2) else None))
    try:
        return _set(scenario, segments, path, value)
    except ConfigError as exc:
        if str(exc).startswith("--param"):
            raise
        raise ConfigError(f"--param {path}={value}: {exc}") from None
    except ValueError as exc:  # the dataclasses' own validation
        raise ConfigError(f"--param {path}={value}: {exc}") from None


def seeded(scenario: Scenario, seed: int) -> Scenario:
    """``scenario`` with ``seed`` added to its network, gust and fault seeds."""
    network = dataclasses.replace(scenario.network, seed=scenario.network.seed + seed)
    gusts = tuple(dataclasses.replace(g, seed=g.seed + seed) for g in scenario.gusts)
    faults = (None if scenario.faults is None
              else dataclasses.replace(scenario.faults, seed=scenario.faults.seed + seed))
    return scenario.replace(network=network, gusts=gusts, faults=faults)


def random_sources(scenario: Scenario) -> tuple[str, ...]:
    """What the seeds vary in ``scenario``: ``"network"``, ``"gusts"``, ``"faults"``."""
    out = []
    if scenario.network.loss > 0 or scenario.network.duplicate > 0:
        out.append("network")
    if any(any(v > 0 for v in g.std) for g in scenario.gusts):
        out.append("gusts")
    if scenario.faults is not None:
        out.append("faults")
    return tuple(out)


def sweep_points(scenario: Scenario, params: Sequence[SweepParam]
                 ) -> list[tuple[dict[str, Any], Scenario]]:
    """Every point of the grid: its parameter values and its validated scenario."""
    paths = [p.path for p in params]
    if len(set(paths)) != len(paths):
        raise bad_value("--param", paths, "each path once")
    points = []
    for values in itertools.product(*(p.values for p in params)):
        s = scenario
        for p, v in zip(params, values, strict=True):
            s = apply_param(s, p.path, v)
        points.append((dict(zip(paths, values, strict=True)), s))
    return points


def _column_type(values: Iterable[Any]) -> str:
    values = list(values)
    if all(isinstance(v, bool) for v in values):
        return "bool"
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return "int64"
    if all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return "float64"
    return "string"


def sweep_columns(params: Sequence[SweepParam]) -> dict[str, str]:
    """Columns of a sweep's table: ``point``, one per parameter, then the run columns."""
    reserved = set(ROW_COLUMNS) | {"point"}
    clash = [p.path for p in params if p.path in reserved]
    if clash:
        raise bad_value("--param", clash[0], "a path that is not a column name of the table")
    return {"point": "int64", **{p.path: _column_type(p.values) for p in params},
            **ROW_COLUMNS}


def sweep_items(scenario: Scenario, params: Sequence[SweepParam], seeds: Sequence[int], *,
                save_trajectories: bool = False) -> list[RunItem]:
    """One item per (point, seed); run ``point * len(seeds) + j`` for the ``j``-th seed."""
    seeds = list(seeds)
    items = []
    for k, (values, s) in enumerate(sweep_points(scenario, params)):
        for j, seed in enumerate(seeds):
            items.append(RunItem(run=k * len(seeds) + j, seed=int(seed), scenario=seeded(s, seed),
                                 columns={"point": k, **values},
                                 save_trajectories=save_trajectories))
    return items


def _mean(values: Iterable[Any]) -> float:
    v = [float(x) for x in values if x is not None and not (isinstance(x, float) and
                                                             math.isnan(x))]
    return float(np.mean(v)) if v else float("nan")


def _max(values: Iterable[Any]) -> float:
    v = [float(x) for x in values if x is not None and not (isinstance(x, float) and
                                                             math.isnan(x))]
    return float(np.max(v)) if v else float("nan")


def point_table(rows: Sequence[Mapping[str, Any]], paths: Sequence[str]) -> list[dict[str, Any]]:
    """One row per grid point: its values, runs, landing rate, theta updates, messages.

    ``message_ratio`` is the mean of each run's messages over the periodic baseline's;
    ``worst_step_ms`` the largest step time of any run of the point (machine-dependent).
    """
    groups: dict[int, list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(int(r["point"]), []).append(r)
    table = []
    for point, g in sorted(groups.items()):
        table.append({**{p: g[0][p] for p in paths}, "runs": len(g),
                      "landing_rate": _mean([bool(r["landed"]) for r in g]),
                      "rendezvous_rate": _mean([bool(r["rendezvous"]) for r in g]),
                      "all_qps_solved": _mean([bool(r["feasible_all_steps"]) for r in g]),
                      "theta_updates": _mean([r["theta_updates"] for r in g]),
                      "messages": _mean([r["messages_sent"] for r in g]),
                      "message_ratio": _mean([r["message_ratio"] for r in g]),
                      "worst_step_ms": _max([r["step_ms_max"] for r in g]),
                      "errors": sum(str(r["reason"]).startswith("error") for r in g),
                      "point": point})
    return table


@dataclass(frozen=True)
class SweepResult:
    """Rows (sorted by run), the per-point table and the output folder of a sweep."""

    rows: list[dict[str, Any]]
    table: list[dict[str, Any]]
    out_dir: Path | None
    recomputed: int = 0
    #: Damaged parts the resume set aside (``rows/.damaged-part-NNNNNN.parquet``), whose runs
    #: it computed again.
    set_aside: tuple[Path, ...] = ()


def run_sweep(scenario: Scenario, params: Sequence[SweepParam], seeds: Sequence[int], *,
              out_dir: str | Path | None = None, executor: Executor | None = None,
              progress: bool | Progress = False, resume: bool = False,
              save_trajectories: bool = False) -> SweepResult:
    """Run the grid of ``params`` times ``seeds`` (or, with ``resume``, its missing runs).

    Parameters
    ----------
    scenario
        The scenario the points are derived from.
    params
        The swept parameters (their product is the grid).
    seeds
        Seeds of each point (see the module docstring for what they vary).
    out_dir
        The store folder (``store.json``, ``rows/``, and at the end ``table.json``);
        ``None`` keeps the rows in memory.
    executor
        Where the runs go (default a process pool, closed at the end).
    progress
        ``True`` for a tqdm bar on stderr, or a ``progress(done, total)`` callback.
    resume
        Add only the runs missing from the store in ``out_dir``.
    save_trajectories
        Also store each run's arrays.
    """
    from sim.campaign.core import records

    items = sweep_items(scenario, params, seeds, save_trajectories=save_trajectories)
    columns = sweep_columns(params)
    config = {"scenario": dumps(scenario), "params": [[p.path, list(p.values)] for p in params],
              "seeds": [int(s) for s in seeds]}
    out = Path(out_dir) if out_dir is not None else None
    store: RunStore | None = None
    done: dict[int, int] = {}
    if out is not None and resume:
        meta = read_meta(out)
        if meta.get("kind") != "sweep" or meta["config"] != results_json(config):
            raise ConfigError(f"resume: {str(out)!r} holds another sweep (or no sweep); "
                              "resume it with the same scenario, --param and --seeds")
        store = RunStore.open(out)
        done = store.done()
    elif out is not None:
        store = RunStore.create(out, kind="sweep", config=config, columns=columns,
                                planned=len(items))
    todo = [it for it in items if it.run not in done]
    memory: list[dict[str, Any]] = []

    def on_row(row: dict[str, Any], arrays: dict[str, np.ndarray] | None) -> None:
        if store is None:
            memory.append(row)
            return
        store.write(row)
        if arrays is not None:
            store.save_trajectories(row["run"], arrays)

    own = executor is None
    executor = executor if executor is not None else ProcessExecutor()
    callback: Progress | None = None
    close: Callable[[], None] = lambda: None  # noqa: E731
    if progress is True:
        callback, close = tqdm_progress("sweep", len(items), len(done))
    elif progress is not False:
        callback = progress
    try:
        count = execute(todo, executor, on_row=on_row, progress=callback,
                        done_before=len(done), total=len(items))
    finally:
        close()
        if own:
            getattr(executor, "close", lambda: None)()
        if store is not None:
            store.close()
    rows = (records(load_campaign(out)) if out is not None
            else sorted(memory, key=lambda r: r["run"]))
    table = point_table(rows, [p.path for p in params])
    if out is not None:
        results.write_summary(out / "table.json", {"params": config["params"],
                                                   "seeds": config["seeds"], "table": table})
    return SweepResult(rows=rows, table=table, out_dir=out, recomputed=count if resume else 0,
                       set_aside=tuple(store.set_aside) if store is not None else ())


def results_json(obj: Any) -> Any:
    """``obj`` as it reads back from JSON (tuples as lists), to compare with a stored config."""
    import json

    return json.loads(results.dumps_json(obj))


def scenario_of(meta: Mapping[str, Any]) -> tuple[Scenario, list[SweepParam], list[int]]:
    """The scenario, parameters and seeds stored in a sweep's ``store.json``.

    Raises
    ------
    ConfigError
        If the store holds something other than a sweep, or its config is not a sweep's
        (``scenario``, ``params``, ``seeds``).
    """
    if meta.get("kind") != "sweep":
        raise ConfigError(f"resume: the store holds a {meta.get('kind')!r}, expected a sweep")
    config = meta["config"]
    try:
        s = loads(config["scenario"], source="store.json")
        params = [SweepParam(path=p, values=tuple(v)) for p, v in config["params"]]
        seeds = [int(seed) for seed in config["seeds"]]
    except ConfigError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"store.json: got a damaged sweep config ({type(exc).__name__}: "
                          f"{exc}), expected its scenario, params and seeds") from None
    return s, params, seeds


# -- plots -----------------------------------------------------------------------------------

#: What the sweep figure shows, per panel: (column of :func:`point_table`, label).
PANELS = (("landing_rate", "landing rate"), ("theta_updates", "theta updates (mean)"),
          ("message_ratio", "messages / periodic (mean)"),
          ("worst_step_ms", "worst step time, ms"))


def plot_sweep(table: Sequence[Mapping[str, Any]], paths: Sequence[str], path: str | Path
               ) -> Path:
    """Curves (one parameter) or heat maps (two) of :data:`PANELS`; saved as a PNG.

    With more than two parameters, curves against the first, one per combination of the rest.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5), constrained_layout=True)
    first = list(dict.fromkeys(r[paths[0]] for r in table))
    numeric = all(isinstance(v, int | float) for v in first)
    xs = first if numeric else list(range(len(first)))
    if len(paths) == 2:
        second = list(dict.fromkeys(r[paths[1]] for r in table))
        for ax, (key, label) in zip(axes.flat, PANELS, strict=True):
            grid = np.full((len(second), len(first)), np.nan)
            for r in table:
                grid[second.index(r[paths[1]]), first.index(r[paths[0]])] = r[key]
            image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
            ax.set_xticks(range(len(first)), [str(v) for v in first], rotation=45)
            ax.set_yticks(range(len(second)), [str(v) for v in second])
            ax.set_xlabel(paths[0])
            ax.set_ylabel(paths[1])
            ax.set_title(label)
            fig.colorbar(image, ax=ax)
    else:
        groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
        for r in table:
            groups.setdefault(tuple(r[p] for p in paths[1:]), []).append(r)
        for ax, (key, label) in zip(axes.flat, PANELS, strict=True):
            for rest, g in groups.items():
                name = ", ".join(f"{p}={v}" for p, v in zip(paths[1:], rest, strict=True))
                ax.plot([xs[first.index(r[paths[0]])] for r in g], [r[key] for r in g],
                        marker="o", label=name or None)
            if not numeric:
                ax.set_xticks(xs, [str(v) for v in first])
            ax.set_xlabel(paths[0])
            ax.set_title(label)
            ax.grid(alpha=0.3)
            if len(groups) > 1:
                ax.legend(fontsize="small")
    out = Path(path)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


# -- the loss sweep as a sweep -----------------------------------------------------------------

#: Columns of a loss-sweep row.
SWEEP_COLUMNS = ("loss", "resend", "seed", "landed", "rendezvous", "messages_sent",
                 "messages_resent", "messages_acks", "theta_disagreement_max",
                 "disagreement_steps", "theta_disagreement_final", "reason")


def loss_sweep(scenario: Scenario, losses: Iterable[float], seeds: Iterable[int], *,
               resends: Sequence[str] = ("none", "ack"), resend_after: int = 3,
               executor: Executor | None = None,
               progress: bool | Progress = False) -> list[dict[str, Any]]:
    """Run ``scenario`` for every loss probability, network seed and agreement mechanism.

    The sweep of ``network.loss`` x ``network.resend`` (:func:`run_sweep`) with
    ``network.resend_after`` set. Returns one row per run (:data:`SWEEP_COLUMNS`), sorted by
    loss, mechanism and seed; aggregate them with :func:`sweep_table`.
    """
    base = apply_param(scenario, "network.resend_after", resend_after)
    params = [SweepParam(path="network.loss", values=tuple(float(v) for v in losses)),
              SweepParam(path="network.resend", values=tuple(resends))]
    result = run_sweep(base, params, [int(s) for s in seeds], executor=executor,
                       progress=progress)
    rows = [{"loss": r["network.loss"], "resend": r["network.resend"],
             **{k: r.get(k) for k in SWEEP_COLUMNS[2:]}} for r in result.rows]
    return sorted(rows, key=lambda r: (r["loss"], r["resend"], r["seed"]))


def sweep_table(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (loss, mechanism): runs, how many landed and reached rendezvous (counts, out of
    ``runs``), mean messages and disagreement (m)."""
    groups: dict[tuple[float, str], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault((r["loss"], r["resend"]), []).append(r)
    return [{"loss": loss, "resend": resend, "runs": len(g),
             "landed": sum(bool(r["landed"]) for r in g),
             "rendezvous": sum(bool(r["rendezvous"]) for r in g),
             "messages": _mean([r.get("messages_sent") for r in g]),
             "disagreement_max_m": _mean([r.get("theta_disagreement_max") for r in g]),
             "disagreement_steps": _mean([r.get("disagreement_steps") for r in g]),
             "disagreement_final_m": _mean([r.get("theta_disagreement_final") for r in g])}
            for (loss, resend), g in sorted(groups.items())]
