"""The run store: one row per run, written as each run completes, resumable, read as one table.

Layout of a store folder ``DIR``::

    DIR/store.json                 what was planned: kind, config, columns and their types
    DIR/rows/part-000000.parquet   complete Parquet part files (pyarrow), each written to a
    DIR/rows/part-000001.parquet   temporary file and renamed, so a part is whole or absent
    DIR/rows/.pending-000002.jsonl rows not yet in a part: one JSON line per run, appended and
                                   flushed as the run completes
    DIR/trajectories/run-000017.npz   each run's arrays, with ``--save-trajectories``

A row is keyed by its run index ``run`` (and carries its ``seed``). It is appended to the
pending journal and flushed to the operating system the moment its result arrives, so killing
the process (even with ``SIGKILL``) at any moment loses only the runs still in flight; a line
cut short by the kill fails to parse and is dropped (that run is computed again). Every
``part_rows`` rows (or ``part_seconds`` seconds) the journal becomes a Parquet part (temporary
file, then rename, then the journal is removed; a journal whose part exists is a leftover of a
kill between the two and is ignored). Opening a store again (``--resume``) turns leftover
journals into parts, and :meth:`RunStore.done` tells which runs are already there.

A damaged store is a one-line :class:`~ltv_mpc.errors.ConfigError` naming the file: a
``store.json`` that is not the JSON written here (nothing can be resumed without it), or a part
that does not read back whole (truncated, overwritten). Parts are renamed into place whole, so
a damaged part comes from outside (a disk, a copy); reading (:func:`load_campaign`) refuses
it, and resuming (:meth:`RunStore.open`) sets it aside as ``rows/.damaged-part-NNNNNN.parquet``
(kept, ignored from then on) and lists it in :attr:`RunStore.set_aside`: its runs are no longer
:meth:`~RunStore.done`, so the resumed campaign computes them again, with their own seeds.

Parquet parts rather than one file per run: a part holds hundreds of rows behind one footer
(10^6 runs are a few thousand files, not a million), and the journal keeps the per-row cost
at one line of JSON. Files whose name starts with ``.`` are ignored by
:func:`pyarrow.dataset.dataset`, so ``pyarrow.dataset.dataset("DIR/rows")`` reads the parts
(every row of a finished or resumed campaign) and :func:`load_campaign` reads the parts and
the journals (also the rows of a campaign killed a moment ago).
"""

from __future__ import annotations

import json
import os
import re
import time
from collections.abc import Mapping
from pathlib import Path
from typing import IO, Any

import numpy as np

from ltv_mpc.errors import ConfigError, bad_value
from sim import results

#: Column types a store accepts (Arrow type names).
TYPES = ("int64", "float64", "bool", "string")

STORE_FILE = "store.json"
ROWS = "rows"
TRAJECTORIES = "trajectories"


def _schema(columns: Mapping[str, str]) -> Any:
    import pyarrow as pa

    return pa.schema([(name, {"int64": pa.int64(), "float64": pa.float64(),
                              "bool": pa.bool_(), "string": pa.string()}[kind])
                      for name, kind in columns.items()])


def _valid_rows(path: Path) -> list[dict[str, Any]]:
    """The complete JSON lines of a journal (a line cut short by a kill is dropped)."""
    rows = []
    with path.open("r", encoding="utf-8") as f:
        for line in f:
            if not line.endswith("\n"):
                break
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                break
    return rows


def _part_damage(part: Path, columns: Mapping[str, str]) -> str | None:
    """``None`` if the part reads back whole with the store's columns, else why not."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(part, schema=_schema(columns))
    except (pa.ArrowException, OSError) as exc:
        text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        text = re.sub(r"^Could not open Parquet input source '[^']*': ", "", text)
        return text.split(". ")[0].rstrip(".")[:100]
    if table.num_rows == 0:
        return "no rows"
    return None


def _damaged_part_error(part: Path, why: str) -> ConfigError:
    return ConfigError(f"{part}: got a damaged Parquet part ({why}), expected a whole part of "
                       f"the store; --resume {part.parent.parent} sets it aside and computes "
                       "its runs again")


def _write_part(rows_dir: Path, seq: int, rows: list[dict[str, Any]],
                columns: Mapping[str, str]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in rows],
                                 schema=_schema(columns))
    final = rows_dir / f"part-{seq:06d}.parquet"
    tmp = rows_dir / f".part-{seq:06d}.parquet.tmp"
    pq.write_table(table, tmp)
    os.replace(tmp, final)
    return final


def _seq(path: Path) -> int:
    return int(path.name.split("-")[1].split(".")[0])


class RunStore:
    """A store folder opened for writing (see the module docstring).

    Use :meth:`create` for a new store and :meth:`open` to resume one.

    Parameters
    ----------
    path
        The store folder.
    meta
        The contents of ``store.json``.
    part_rows
        Rows per Parquet part.
    part_seconds
        Longest time a row waits in the journal before its part is written, seconds.
    """

    def __init__(self, path: Path, meta: dict[str, Any], *, part_rows: int = 500,
                 part_seconds: float = 60.0) -> None:
        self.path = path
        self.meta = meta
        self.columns: dict[str, str] = dict(meta["columns"])
        self.part_rows = part_rows
        self.part_seconds = part_seconds
        self.rows_dir = path / ROWS
        parts = sorted(self.rows_dir.glob("part-*.parquet"))
        self._seq = max((_seq(p) for p in parts), default=-1) + 1
        self._buffer: list[dict[str, Any]] = []
        self._journal: IO[str] | None = None
        self._opened_at = 0.0
        #: Damaged parts moved aside on opening (their new paths); their runs are not done.
        self.set_aside: list[Path] = self._set_aside_damaged(parts)
        self.recovered = self._compact_journals()

    @classmethod
    def create(cls, path: str | Path, *, kind: str, config: Mapping[str, Any],
               columns: Mapping[str, str], planned: int, **kwargs: Any) -> RunStore:
        """Create a new store; an existing store in ``path`` is an error (resume it instead)."""
        path = Path(path)
        if (path / STORE_FILE).exists():
            raise ConfigError(f"out: {str(path)!r} already holds a campaign; resume it with "
                              f"--resume {path} or choose another folder")
        for name, kind_ in columns.items():
            if kind_ not in TYPES:
                raise bad_value(f"columns[{name!r}]", kind_, f"one of {', '.join(TYPES)}")
        (path / ROWS).mkdir(parents=True, exist_ok=True)
        meta = {"version": 1, "kind": kind, "planned": planned, "config": dict(config),
                "columns": dict(columns)}
        tmp = path / f".{STORE_FILE}.tmp"
        tmp.write_text(results.dumps_json(meta, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, path / STORE_FILE)
        return cls(path, meta, **kwargs)

    @classmethod
    def open(cls, path: str | Path, **kwargs: Any) -> RunStore:
        """Open an existing store to add the missing runs."""
        return cls(Path(path), read_meta(path), **kwargs)

    def _set_aside_damaged(self, parts: list[Path]) -> list[Path]:
        """Rename the parts that do not read back whole to ``.damaged-part-NNNNNN.parquet``."""
        moved = []
        for part in parts:
            if _part_damage(part, self.columns) is None:
                continue
            target = part.with_name(f".damaged-{part.name}")
            n = 1
            while target.exists():
                target = part.with_name(f".damaged-{part.stem}-{n}.parquet")
                n += 1
            os.replace(part, target)
            moved.append(target)
        return moved

    def _compact_journals(self) -> int:
        """Turn leftover journals into parts; return how many rows they held."""
        count = 0
        for journal in sorted(self.rows_dir.glob(".pending-*.jsonl")):
            seq = _seq(journal)
            if not (self.rows_dir / f"part-{seq:06d}.parquet").exists():
                rows = _valid_rows(journal)
                if rows:
                    _write_part(self.rows_dir, self._seq, rows, self.columns)
                    self._seq += 1
                    count += len(rows)
            journal.unlink()
        return count

    def done(self) -> dict[int, int]:
        """``{run: seed}`` of the runs whose rows are stored."""
        table = _read_parts(self.path, self.columns, ["run", "seed"])
        done = dict(zip(table.column("run").to_pylist(), table.column("seed").to_pylist(),
                        strict=True))
        done.update({r["run"]: r["seed"] for r in self._buffer})
        return done

    def write(self, row: Mapping[str, Any]) -> None:
        """Append one row to the journal (flushed at once) and write a part when one is due."""
        unknown = set(row) - set(self.columns)
        if unknown:
            raise bad_value("row", sorted(unknown)[0], "a column of the store")
        if self._journal is None:
            path = self.rows_dir / f".pending-{self._seq:06d}.jsonl"
            self._journal = path.open("a", encoding="utf-8")
            self._opened_at = time.monotonic()
        clean = {c: row.get(c) for c in self.columns}
        self._journal.write(json.dumps(clean, allow_nan=True) + "\n")
        self._journal.flush()
        self._buffer.append(clean)
        if (len(self._buffer) >= self.part_rows
                or time.monotonic() - self._opened_at >= self.part_seconds):
            self.flush()

    def flush(self) -> None:
        """Write the journal's rows as a part and remove the journal."""
        if self._journal is None:
            return
        self._journal.close()
        self._journal = None
        journal = self.rows_dir / f".pending-{self._seq:06d}.jsonl"
        if self._buffer:
            _write_part(self.rows_dir, self._seq, self._buffer, self.columns)
        journal.unlink()
        self._buffer = []
        self._seq += 1

    def save_trajectories(self, run: int, arrays: Mapping[str, np.ndarray]) -> Path:
        """Write ``trajectories/run-NNNNNN.npz`` (temporary file, then rename)."""
        folder = self.path / TRAJECTORIES
        folder.mkdir(exist_ok=True)
        tmp = folder / f".run-{run:06d}.tmp.npz"
        results.save_arrays(tmp, dict(arrays))
        final = folder / f"run-{run:06d}.npz"
        os.replace(tmp, final)
        return final

    def close(self) -> None:
        """Write the last part."""
        self.flush()


def read_meta(path: str | Path) -> dict[str, Any]:
    """The ``store.json`` of a store folder.

    Raises
    ------
    FileNotFoundError
        If ``path`` holds no store.
    ConfigError
        Naming the file, if it is not the JSON written by :meth:`RunStore.create` (a mapping
        with a string ``kind``, a ``config`` mapping and ``columns`` of the store's types,
        ``run`` and ``seed`` among them).
    """
    file = Path(path) / STORE_FILE
    if not file.is_file():
        raise FileNotFoundError(f"no campaign in {str(path)!r} (no {STORE_FILE})")
    expected = ("the JSON the store was created with (kind, config, columns); it cannot be "
                "resumed without it")
    try:
        meta = json.loads(file.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        why = (f"invalid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
               if isinstance(exc, json.JSONDecodeError) else "bytes that are not UTF-8")
        raise ConfigError(f"{file}: got {why}, expected {expected}") from None
    problem = _meta_problem(meta)
    if problem is not None:
        raise ConfigError(f"{file}: got {problem}, expected {expected}")
    return dict(meta)


def _meta_problem(meta: Any) -> str | None:
    """What is wrong with the contents of a ``store.json``, or ``None``."""
    if not isinstance(meta, dict):
        return f"a JSON {type(meta).__name__}, not an object"
    if not isinstance(meta.get("kind"), str):
        return "no string 'kind'"
    if not isinstance(meta.get("config"), dict):
        return "no 'config' object"
    columns = meta.get("columns")
    if not isinstance(columns, dict):
        return "no 'columns' object"
    bad = [f"{name}: {kind!r}" for name, kind in columns.items() if kind not in TYPES]
    if bad:
        return f"column {bad[0]} (not one of {', '.join(TYPES)})"
    if columns.get("run") != "int64" or columns.get("seed") != "int64":
        return "columns without int64 'run' and 'seed'"
    return None


def _read_parts(path: Path, columns: Mapping[str, str], names: list[str] | None = None) -> Any:
    import pyarrow as pa
    import pyarrow.dataset as ds

    schema = _schema(columns)
    parts = sorted((path / ROWS).glob("part-*.parquet"))
    if not parts:
        table = schema.empty_table()
    else:
        try:
            table = ds.dataset([str(p) for p in parts], format="parquet",
                               schema=schema).to_table()
        except (pa.ArrowException, OSError):
            for part in parts:  # name the first damaged one
                why = _part_damage(part, columns)
                if why is not None:
                    raise _damaged_part_error(part, why) from None
            raise
    return table.select(names) if names is not None else table


def load_campaign(path: str | Path) -> Any:
    """The table of a campaign (or sweep) folder as a :class:`pandas.DataFrame`.

    One row per stored run, sorted by ``run``: the Parquet parts and the journal of a campaign
    that was killed and not yet resumed. Columns as in ``store.json``; integer columns with
    missing values come back as floats.

    Raises
    ------
    FileNotFoundError
        If ``path`` holds no store.
    ConfigError
        Naming the damaged file: a ``store.json`` that is not the store's JSON, or a part that
        does not read back whole (resuming the store sets it aside and computes its runs
        again).
    """
    import pyarrow as pa

    path = Path(path)
    columns = read_meta(path)["columns"]
    tables = [_read_parts(path, columns)]
    pending = [r for j in sorted((path / ROWS).glob(".pending-*.jsonl"))
               if not (path / ROWS / f"part-{_seq(j):06d}.parquet").exists()
               for r in _valid_rows(j)]
    if pending:
        tables.append(pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in pending],
                                           schema=_schema(columns)))
    frame = pa.concat_tables(tables).to_pandas()
    frame = frame.drop_duplicates(subset="run", keep="first").sort_values("run")
    return frame.reset_index(drop=True)
