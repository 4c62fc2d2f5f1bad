"""The run store: rows survive a kill at any moment, parts are whole, one table reads back."""

from __future__ import annotations

import json

import pyarrow.dataset as ds
import pytest

from ltv_mpc import ConfigError
from sim.campaign.store import RunStore, load_campaign

COLUMNS = {"run": "int64", "seed": "int64", "landed": "bool", "reason": "string",
           "x": "float64"}


def _row(i: int) -> dict:
    return {"run": i, "seed": 3, "landed": i % 2 == 0, "reason": None if i % 2 == 0 else "no",
            "x": i / 4}


def _store(path, **kwargs) -> RunStore:
    return RunStore.create(path, kind="test", config={"a": 1}, columns=COLUMNS, planned=10,
                           **kwargs)


def test_rows_become_parquet_parts_that_pyarrow_dataset_reads(tmp_path):
    store = _store(tmp_path, part_rows=4)
    for i in range(10):
        store.write(_row(i))
    assert len(list((tmp_path / "rows").glob("part-*.parquet"))) == 2  # 8 rows in parts
    store.close()
    table = ds.dataset(tmp_path / "rows", format="parquet").to_table()
    assert sorted(table.column("run").to_pylist()) == list(range(10))
    frame = load_campaign(tmp_path)
    assert frame["run"].tolist() == list(range(10))
    assert frame["x"].tolist() == [i / 4 for i in range(10)]
    assert frame["reason"].isna().tolist() == [i % 2 == 0 for i in range(10)]
    assert str(frame["run"].dtype) == "int64" and str(frame["landed"].dtype) == "bool"


def test_a_killed_writer_loses_no_completed_row_and_a_cut_line_is_dropped(tmp_path):
    store = _store(tmp_path, part_rows=4)
    for i in range(6):
        store.write(_row(i))
    # simulate SIGKILL: no close(); then a line cut short by the kill
    journal = next((tmp_path / "rows").glob(".pending-*.jsonl"))
    with journal.open("a") as f:
        f.write(json.dumps(_row(6))[:12])
    assert load_campaign(tmp_path)["run"].tolist() == list(range(6))
    reopened = RunStore.open(tmp_path)
    assert reopened.recovered == 2 and sorted(reopened.done()) == list(range(6))
    assert not list((tmp_path / "rows").glob(".pending-*"))
    assert ds.dataset(tmp_path / "rows", format="parquet").to_table().num_rows == 6


def test_a_journal_whose_part_was_written_is_not_counted_twice(tmp_path):
    store = _store(tmp_path, part_rows=3)
    for i in range(3):
        store.write(_row(i))
    # a kill between the part's rename and the journal's removal: the journal is back
    (tmp_path / "rows" / ".pending-000000.jsonl").write_text(
        "".join(json.dumps(_row(i)) + "\n" for i in range(3)))
    assert load_campaign(tmp_path)["run"].tolist() == [0, 1, 2]
    reopened = RunStore.open(tmp_path)
    assert reopened.recovered == 0 and sorted(reopened.done()) == [0, 1, 2]


def test_a_store_is_not_created_twice_and_rows_are_checked(tmp_path):
    store = _store(tmp_path)
    with pytest.raises(ConfigError, match="resume"):
        _store(tmp_path)
    with pytest.raises(ConfigError, match="row"):
        store.write({**_row(0), "typo": 1})
    with pytest.raises(ConfigError, match="columns"):
        RunStore.create(tmp_path / "b", kind="t", config={}, columns={"run": "int32"}, planned=1)
    with pytest.raises(FileNotFoundError, match="no campaign"):
        load_campaign(tmp_path / "nothing")
