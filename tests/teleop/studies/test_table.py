"""A study's results table: parts written as runs finish, compacted into results.parquet."""

import pyarrow.parquet as pq
import pytest

from teleop.results.outputs import OutputError
from teleop.studies import table


def _table(out, resume=False, force=False, compact_every=50):
    schema = table.schema({"seed": (1, 2, 3)}, ("rms_e_w",))
    return table.Table(out, schema, {"study": "t"}, resume=resume, force=force, compact_every=compact_every)


def _row(i: int) -> dict:
    return {"run": i, "run_id": f"id{i}", "seed": i + 1, "rms_e_w": 0.5 * i, "wall_s": 0.1, "worker": "w",
            "error": None}


def test_a_resumed_table_reads_the_compacted_rows_and_the_parts_after_them(tmp_path):
    t = _table(tmp_path / "s", compact_every=2).open()
    for i in range(3):
        t.append(_row(i))
    assert (tmp_path / "s" / table.RESULTS).is_file()                   # rows 0 and 1, compacted
    assert [p.name for p in (tmp_path / "s" / table.PARTS).iterdir()] == ["id2.parquet"]
    again = _table(tmp_path / "s", resume=True)
    assert again.read().to_pylist() == t.read().to_pylist() == [{**_row(i), "T1": None, "T2": None, "alpha_m": None,
                                                                 "alpha_s": None, "case": None, "duration": None,
                                                                 "scenario": None, "scheme": None} for i in range(3)]
    assert again.finished() == {"id0", "id1", "id2"}


def test_a_compaction_writes_the_rows_it_holds_and_reads_no_part_back(tmp_path):
    t = _table(tmp_path / "s").open()
    for i in range(3):
        t.append(_row(i))
    (tmp_path / "s" / table.PARTS / "id1.parquet").write_bytes(b"not a parquet file")   # never read again
    t.close()
    assert [r["rms_e_w"] for r in table.read(tmp_path / "s" / table.RESULTS)] == [0.0, 0.5, 1.0]
    assert not (tmp_path / "s" / table.PARTS).exists()


def test_force_forgets_the_rows_of_the_study_it_replaces(tmp_path):
    old = _table(tmp_path / "s").open()
    old.append(_row(0))
    old.close()
    new = _table(tmp_path / "s", force=True)
    assert [r["run_id"] for r in new.read().to_pylist()] == ["id0"]   # the directory as it is, until open
    new.open()
    new.append(_row(1))
    assert [r["run_id"] for r in new.read().to_pylist()] == ["id1"]


def test_a_resumed_table_compacts_the_rows_of_before_with_its_own(tmp_path):
    t = _table(tmp_path / "s", compact_every=2).open()
    for i in range(3):   # rows 0 and 1 compacted, row 2 a part, as a killed study leaves them
        t.append(_row(i))
    again = _table(tmp_path / "s", resume=True)
    assert again.finished() == {"id0", "id1", "id2"}
    again.open()
    again.append(_row(3))
    again.close()
    assert [r["run_id"] for r in table.read(tmp_path / "s" / table.RESULTS)] == ["id0", "id1", "id2", "id3"]
    assert not (tmp_path / "s" / table.PARTS).exists()


def test_a_resumed_table_refuses_a_file_with_other_columns(tmp_path):
    """A study directory whose files another version wrote with other column names (here the
    scheme's column under its old name, setting) is refused, not read with that column empty."""
    t = _table(tmp_path / "s").open()
    t.append(_row(0))
    t.close()
    results = pq.read_table(tmp_path / "s" / table.RESULTS)
    old = results.rename_columns(["setting" if name == "scheme" else name for name in results.column_names])
    pq.write_table(old, tmp_path / "s" / table.RESULTS)
    with pytest.raises(OutputError, match=r"results.parquet has columns \['setting'\] where this study has \['scheme'\]"):
        _table(tmp_path / "s", resume=True).finished()
