"""A site's per-message and per-tick records: raw while the run lasts, Parquet once it is assembled.

While it runs, a site appends to DIR/<site>/arrivals.i64 (one row per message it received:
ARRIVAL_COLUMNS, int64) and, at its end, writes DIR/<site>/timing.f64 (each tick's lateness [ns],
float64). Raw files cost the loop nothing but their bytes: 32 B per message and 8 B per tick, 7 MB
for a 100 s real-time run's two sites. Once `teleop launch` (or `teleop assemble`, the Compose
deployment's report) has assembled a run, it keeps them as DIR/<site>/arrivals.parquet and
DIR/<site>/timing.parquet (integers delta-encoded, zstd: a 10 s real-time run's two sites
701 -> 200 KB; docs/performance.md) and removes the raw files. `arrivals` and `lateness_ns` read
either form:

    import pyarrow.parquet as pq
    log = pq.read_table("runs/demo/follower/arrivals.parquet")   # one row per message received
    achieved_ms = (log["recv_wall_ns"].to_numpy() - log["send_wall_ns"].to_numpy()) * 1e-6

The conversion runs in a child process (`python -m teleop.results.sitefiles RUN_DIR`) that leaves
with os._exit, for the reason netem/messagelog.py gives (Arrow's thread pools at interpreter exit).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from netem import messagelog

SITES = ("leader", "follower")
# arrivals.i64's row, in order (in lockstep, recv_wall_ns is when the message's batch arrived).
ARRIVAL_COLUMNS = ("seq", "send_wall_ns", "recv_wall_ns", "imposed_ns")
RAW = {"arrivals": "arrivals.i64", "timing": "timing.f64"}
PARQUET = {"arrivals": "arrivals.parquet", "timing": "timing.parquet"}
CHUNK = 1 << 18   # rows read (and converted) at a time: memory bounded whatever the run's length


def _chunks(site_dir: Path, which: str, columns: tuple[str, ...], dtype) -> tuple[int, Iterator[np.ndarray]]:
    """(rows, chunks): the record `which` of the site, from its raw file or its Parquet table,
    as (CHUNK, len(columns)) arrays of dtype."""
    raw, table = site_dir / RAW[which], site_dir / PARQUET[which]
    width = len(columns)
    if raw.exists() or not table.exists():
        size = raw.stat().st_size if raw.exists() else 0
        row_bytes = width * np.dtype(dtype).itemsize
        if size % row_bytes:
            raise ValueError(f"{raw}: {size} bytes is not a whole number of {row_bytes}-byte rows")

        def from_raw():
            with open(raw, "rb") as fh:
                while (block := np.fromfile(fh, dtype=dtype, count=CHUNK * width)).size:
                    yield block.reshape(-1, width)
        return size // row_bytes, from_raw()
    import pyarrow.parquet as pq

    pf = pq.ParquetFile(table)

    def from_table():
        for batch in pf.iter_batches(batch_size=CHUNK, columns=list(columns)):
            yield np.column_stack([batch.column(name).to_numpy() for name in columns]).astype(dtype, copy=False)
    return pf.metadata.num_rows, from_table()


def arrival_chunks(site_dir: Path) -> tuple[int, Iterator[np.ndarray]]:
    """(rows, chunks of at most CHUNK rows (k, 4) int64 with ARRIVAL_COLUMNS) of the site's arrivals."""
    return _chunks(site_dir, "arrivals", ARRIVAL_COLUMNS, np.int64)


def lateness_chunks(site_dir: Path) -> tuple[int, Iterator[np.ndarray]]:
    """(ticks, chunks of at most CHUNK ticks' lateness [ns], float64) of the site."""
    n, chunks = _chunks(site_dir, "timing", ("lateness_ns",), np.float64)
    return n, (c[:, 0] for c in chunks)


def arrivals(site_dir: Path) -> np.ndarray:
    """The site's arrivals, whole: (n, 4) int64 with ARRIVAL_COLUMNS (a run's statistics read
    them chunk by chunk: arrival_chunks)."""
    _, chunks = arrival_chunks(site_dir)
    return np.concatenate([*chunks, np.empty((0, len(ARRIVAL_COLUMNS)), np.int64)])


def lateness_ns(site_dir: Path) -> np.ndarray:
    """Each tick's lateness [ns], float64, whole (see lateness_chunks)."""
    _, chunks = lateness_chunks(site_dir)
    return np.concatenate([*chunks, np.empty(0)])


def to_parquet(run_dir: Path) -> str | None:
    """Each site's raw records in run_dir replaced by their Parquet tables (None), or left as they
    are, saying why (the reason)."""
    if not any((run_dir / site / name).exists() for site in SITES for name in RAW.values()):
        return None
    return messagelog.in_child("teleop.results.sitefiles", run_dir)


def _write_table(path: Path, chunks, names: tuple[str, ...], integer) -> None:
    """The chunks (k, len(names)) as a Parquet table at path, a row group per chunk (integers
    delta-encoded, zstd); integer(chunk): whether a float chunk's values are all whole (kept as
    int64) — the table's type is the first chunk's."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    writer = None
    try:
        for chunk in chunks:
            cols = [chunk[:, k] for k in range(len(names))]
            if writer is None:
                whole = integer(chunk)
                types = [pa.int64() if whole or c.dtype.kind == "i" else pa.float64() for c in cols]
                schema = pa.schema([pa.field(n, t) for n, t in zip(names, types)])
                ints = [n for n, t in zip(names, types) if pa.types.is_integer(t)]
                writer = pq.ParquetWriter(path, schema, compression="zstd", use_dictionary=False,
                                          column_encoding={n: "DELTA_BINARY_PACKED" for n in ints})
            writer.write_table(pa.table([pa.array(c.astype(t.to_pandas_dtype(), copy=False)) for c, t in zip(cols, types)],
                                        schema=schema))
        if writer is None:   # no rows
            pq.write_table(pa.table({n: pa.array([], pa.int64()) for n in names}), path, compression="zstd")
    finally:
        if writer is not None:
            writer.close()


def _convert(run_dir: Path) -> None:
    """Every raw record first written beside it as Parquet, chunk by chunk; then, all in place,
    the raw files removed."""
    staged = []
    try:
        for site in SITES:
            d = run_dir / site
            for which, names, chunks in (("arrivals", ARRIVAL_COLUMNS, arrival_chunks),
                                         ("timing", ("lateness_ns",), lateness_chunks)):
                if not (d / RAW[which]).exists():
                    continue
                final = d / PARQUET[which]
                tmp = final.with_name(f".{final.name}.partial")
                staged.append((d / RAW[which], final, tmp))
                _, got = chunks(d)
                if which == "timing":
                    got = (c[:, None] for c in got)
                # pacing.pace gives integer nanoseconds: a lateness kept as int64 where it is whole.
                _write_table(tmp, got, names, lambda c: c.size > 0 and bool(np.all(c == np.round(c))))
    except BaseException:   # nothing replaced yet: the raw files stay, the partial tables go
        for _, _, tmp in staged:
            tmp.unlink(missing_ok=True)
        raise
    for raw, final, tmp in staged:
        os.replace(tmp, final)
        raw.unlink()


def main(argv: list[str] | None = None) -> None:
    messagelog.child_main(_convert, "python -m teleop.results.sitefiles RUN_DIR", argv)


if __name__ == "__main__":
    main()
