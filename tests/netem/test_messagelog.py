"""The message log: the proxy's CSV parts become one typed Parquet table, read back the same; a
conversion that fails keeps the CSV."""

import csv
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from netem import messagelog
from teleop.results import realised

ROOT = Path(__file__).resolve().parents[2]


def _write(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(messagelog.COLUMNS)
        w.writerows(rows)


def _row(direction, seq, fate="delivered", forward=True):
    t = seq * 1_000_000
    return [direction, seq, t, 10 + t, 11 + t, t + 400_000, 10 + t + 400_000, 12 + t + 400_000 if forward else "",
            int(fate != "delivered"), 0, fate, 0, 0, 120]


def test_parts_become_one_table_read_back_as_the_csv_was(tmp_path):
    netem = tmp_path / "netem"
    netem.mkdir()
    _write(netem / "messages.csv", [_row("d1", 0), _row("d2", 0, "lost", forward=False), _row("d1", 1)])
    _write(netem / "messages.1.csv", [_row("d1", 2), _row("d2", 1, "queue_drop", forward=False)])
    before = realised.read_proxy_log(tmp_path)
    assert messagelog.to_parquet(netem) is None
    assert sorted(p.name for p in netem.iterdir()) == [messagelog.PARQUET]   # one copy
    table = pq.read_table(netem / messagelog.PARQUET)
    assert table.column_names == [*messagelog.COLUMNS, "part"]
    rows = table.to_pylist()
    assert [(r["part"], r["direction"], r["seq"]) for r in rows] == [(0, "d1", 0), (0, "d1", 1), (0, "d2", 0),
                                                                   (1, "d1", 2), (1, "d2", 1)]
    assert rows[2]["forward_wall_ns"] is None and rows[2]["dropped"] is True and rows[2]["fate"] == "lost"
    assert rows[0]["release_ns"] - rows[0]["send_t_ns"] == 400_000
    after = realised.read_proxy_log(tmp_path)
    for d in ("d1", "d2"):
        assert [a.tolist() for a in before[d].seq_fate()] == [a.tolist() for a in after[d].seq_fate()], d
        assert vars(before[d]).keys() == vars(after[d]).keys()
        for k in ("queue_drops", "corrupted", "duplicated"):
            assert getattr(before[d], k) == getattr(after[d], k), (d, k)
    assert [a.tolist() for a in before["d2"].seq_fate()] == [[0, 1], [1, 2]]   # lost, queue_drop


def test_a_failed_conversion_keeps_the_csv_and_says_why(tmp_path):
    netem = tmp_path / "netem"
    netem.mkdir()
    _write(netem / "messages.csv", [_row("d1", 0), ["d1", "not-a-number"]])
    why = messagelog.to_parquet(netem)
    assert why and "messages.csv" in why, why
    assert sorted(p.name for p in netem.iterdir()) == ["messages.csv"]
    assert messagelog.to_parquet(tmp_path / "nothing-here") == "no message log"


def test_the_documented_reader_runs(tmp_path):
    """docs/networked.md's Python block that reads the log, run on a converted log."""
    netem = tmp_path / "netem"
    netem.mkdir()
    _write(netem / "messages.csv", [_row("d1", 0), _row("d2", 0), _row("d2", 1)])
    assert messagelog.to_parquet(netem) is None
    text = (ROOT / "docs" / "networked.md").read_text()
    (block,) = [b.split("\n", 1)[1] for b in text.split("```python")[1:] if "messages.parquet" in b]
    code = block.split("```")[0].replace("runs/demo/netem/messages.parquet", str(netem / messagelog.PARQUET))
    scope = {}
    exec(code, scope)
    assert scope["imposed_ms"].tolist() == pytest.approx([0.4, 0.4], rel=1e-12)
