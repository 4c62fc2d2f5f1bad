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


# -- a damaged store ---------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "why"), [
    ("{bad\n", "invalid JSON: Expecting property name enclosed in double quotes at line 1 "
               "column 2"),
    ('{"version": 1, "kind": "test", "config": {}', "invalid JSON: Expecting ',' delimiter"),
    ("[]", "a JSON list, not an object"),
    ('{"kind": "test", "config": {}}', "no 'columns' object"),
    ('{"kind": "test", "config": {}, "columns": {"run": "int32", "seed": "int64"}}',
     "column run: 'int32' (not one of int64, float64, bool, string)"),
])
def test_a_damaged_store_json_is_one_line_naming_the_file(tmp_path, text, why):
    store = _store(tmp_path)
    store.write(_row(0))
    store.close()
    (tmp_path / "store.json").write_text(text)
    for read in (load_campaign, RunStore.open):
        with pytest.raises(ConfigError) as info:
            read(tmp_path)
        message = str(info.value)
        assert message.startswith(f"{tmp_path / 'store.json'}: got {why}"), message
        assert "expected the JSON the store was created with" in message and "\n" not in message


def _damaged(tmp_path, cut=0.5):
    """A store of 10 rows in parts of 4, 4, 2, its middle part truncated to ``cut``."""
    store = _store(tmp_path, part_rows=4)
    for i in range(10):
        store.write(_row(i))
    store.close()
    part = tmp_path / "rows" / "part-000001.parquet"
    data = part.read_bytes()
    part.write_bytes(data[:int(len(data) * cut)])
    return part


@pytest.mark.parametrize("cut", [0.0, 0.5, 0.99])
def test_reading_a_store_with_a_truncated_part_names_the_part(tmp_path, cut):
    part = _damaged(tmp_path, cut)
    with pytest.raises(ConfigError) as info:
        load_campaign(tmp_path)
    message = str(info.value)
    assert message.startswith(f"{part}: got a damaged Parquet part ("), message
    assert f"--resume {tmp_path} sets it aside" in message and "\n" not in message


def test_resuming_sets_a_truncated_part_aside_and_its_runs_are_computed_again(tmp_path):
    part = _damaged(tmp_path)
    damaged_bytes = part.read_bytes()
    reopened = RunStore.open(tmp_path, part_rows=4)
    aside = tmp_path / "rows" / ".damaged-part-000001.parquet"
    assert reopened.set_aside == [aside] and not part.exists()
    assert aside.read_bytes() == damaged_bytes  # kept as it was, for inspection
    # the part's rows (runs 4..7) are no longer done: the resume computes them again
    assert sorted(reopened.done()) == [0, 1, 2, 3, 8, 9]
    for i in (4, 5, 6, 7):
        reopened.write(_row(i))
    reopened.close()
    frame = load_campaign(tmp_path)
    assert frame["run"].tolist() == list(range(10))
    assert frame["x"].tolist() == [i / 4 for i in range(10)]
    assert ds.dataset(tmp_path / "rows", format="parquet").to_table().num_rows == 10
    assert RunStore.open(tmp_path).set_aside == []  # the set-aside file is ignored from then on
