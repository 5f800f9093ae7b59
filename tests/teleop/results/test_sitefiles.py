"""The sites' raw arrivals and timing, kept as Parquet once a run is assembled: read back bit for
bit, the raw files gone; a file that does not convert stays raw, and the reason is given; the
reader the module documents runs."""

import textwrap

import numpy as np
import pytest

from teleop.results import sitefiles


def _raw_site(d, arrivals: np.ndarray, lateness: np.ndarray) -> None:
    d.mkdir(parents=True)
    arrivals.astype(np.int64).tofile(d / "arrivals.i64")
    lateness.astype(np.float64).tofile(d / "timing.f64")


def test_raw_records_become_parquet_and_read_back_bit_for_bit(tmp_path):
    rng = np.random.default_rng(7)
    n = 5000
    seq = np.arange(n)
    send = 1_700_000_000_000_000_000 + seq * 1_000_000 + rng.integers(0, 50_000, n)
    arr = np.column_stack([seq, send, send + rng.integers(20_000_000, 80_000_000, n), rng.integers(0, 10**8, n)])
    _raw_site(tmp_path / "leader", arr, rng.integers(-20_000, 2_000_000, 1000).astype(np.float64))  # whole ns
    _raw_site(tmp_path / "follower", arr[:0], rng.normal(0.0, 1e5, 10))   # no arrival; fractional ns
    before = {s: (sitefiles.arrivals(tmp_path / s), sitefiles.lateness_ns(tmp_path / s)) for s in sitefiles.SITES}
    assert sitefiles.to_parquet(tmp_path) is None
    for site in sitefiles.SITES:
        assert sorted(p.name for p in (tmp_path / site).iterdir()) == ["arrivals.parquet", "timing.parquet"]
        got = sitefiles.arrivals(tmp_path / site), sitefiles.lateness_ns(tmp_path / site)
        assert got[0].dtype == np.int64 and got[0].shape == before[site][0].shape
        assert np.array_equal(got[0], before[site][0]) and np.array_equal(got[1], before[site][1])
    assert (tmp_path / "leader" / "arrivals.parquet").stat().st_size < arr.nbytes / 3
    assert sitefiles.to_parquet(tmp_path) is None   # nothing left to convert


def test_a_file_that_does_not_convert_stays_raw_and_the_reason_is_given(tmp_path):
    d = tmp_path / "leader"
    d.mkdir()
    (d / "arrivals.i64").write_bytes(b"\0" * 12)   # not whole rows of 4 int64
    (d / "timing.f64").write_bytes(b"\0" * 16)
    why = sitefiles.to_parquet(tmp_path)
    assert why and "leader/arrivals.i64" in why and "not a whole number of 32-byte rows" in why, why
    assert sorted(p.name for p in d.iterdir()) == ["arrivals.i64", "timing.f64"]


def test_the_documented_reader_runs(tmp_path):
    site = tmp_path / "runs" / "demo" / "follower"
    _raw_site(site, np.array([[0, 10, 60, 50], [1, 20, 75, 50]]), np.zeros(2))
    assert sitefiles.to_parquet(site.parent) is None
    block = "    import pyarrow.parquet as pq\n" + sitefiles.__doc__.split("    import pyarrow.parquet as pq\n")[1]
    code = textwrap.dedent(block.split("\n\n")[0])
    scope = {}
    exec(code.replace('"runs/demo/', f'"{tmp_path}/runs/demo/'), scope)
    assert scope["achieved_ms"].tolist() == pytest.approx([50e-6, 55e-6], rel=1e-12)


def test_a_table_that_cannot_be_written_leaves_the_raw_files_and_no_partial_one(tmp_path, monkeypatch):
    _raw_site(tmp_path / "leader", np.arange(8).reshape(2, 4), np.zeros(3))
    real, calls = sitefiles._write_table, []

    def full_disk(where, *args):   # the first table is written, the second fails half way
        calls.append(where)
        if len(calls) == 2:
            where.write_bytes(b"PAR1")
            raise OSError(28, "No space left on device")
        real(where, *args)

    monkeypatch.setattr(sitefiles, "_write_table", full_disk)
    with pytest.raises(OSError):
        sitefiles._convert(tmp_path)
    assert sorted(p.name for p in (tmp_path / "leader").iterdir()) == ["arrivals.i64", "timing.f64"]
