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
from pathlib import Path

import numpy as np

from netem import messagelog

SITES = ("leader", "follower")
# arrivals.i64's row, in order (in lockstep, recv_wall_ns is when the message's batch arrived).
ARRIVAL_COLUMNS = ("seq", "send_wall_ns", "recv_wall_ns", "imposed_ns")
RAW = {"arrivals": "arrivals.i64", "timing": "timing.f64"}
PARQUET = {"arrivals": "arrivals.parquet", "timing": "timing.parquet"}


def arrivals(site_dir: Path) -> np.ndarray:
    """The site's arrivals, (n, 4) int64 with ARRIVAL_COLUMNS, from arrivals.i64 or arrivals.parquet."""
    raw = site_dir / RAW["arrivals"]
    if raw.exists() or not (site_dir / PARQUET["arrivals"]).exists():
        return np.fromfile(raw, dtype=np.int64).reshape(-1, len(ARRIVAL_COLUMNS))
    import pyarrow.parquet as pq

    table = pq.read_table(site_dir / PARQUET["arrivals"], columns=list(ARRIVAL_COLUMNS))
    return np.column_stack([table[name].to_numpy() for name in ARRIVAL_COLUMNS]).astype(np.int64, copy=False)


def lateness_ns(site_dir: Path) -> np.ndarray:
    """Each tick's lateness [ns], float64, from timing.f64 or timing.parquet."""
    raw = site_dir / RAW["timing"]
    if raw.exists() or not (site_dir / PARQUET["timing"]).exists():
        return np.fromfile(raw, dtype=np.float64)
    import pyarrow.parquet as pq

    return pq.read_table(site_dir / PARQUET["timing"])["lateness_ns"].to_numpy().astype(np.float64)


def to_parquet(run_dir: Path) -> str | None:
    """Each site's raw records in run_dir replaced by their Parquet tables (None), or left as they
    are, saying why (the reason)."""
    if not any((run_dir / site / name).exists() for site in SITES for name in RAW.values()):
        return None
    return messagelog.in_child("teleop.results.sitefiles", run_dir)


def _convert(run_dir: Path) -> None:
    """Every raw record first written beside it as Parquet; then, all in place, the raw files removed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    done = []
    for site in SITES:
        d = run_dir / site
        if (d / RAW["arrivals"]).exists():
            try:
                a = arrivals(d)
            except ValueError as exc:   # not whole rows
                raise ValueError(f"{d / RAW['arrivals']}: {exc}") from None
            done.append((d / RAW["arrivals"], d / PARQUET["arrivals"],
                         pa.table({name: a[:, k] for k, name in enumerate(ARRIVAL_COLUMNS)})))
        if (d / RAW["timing"]).exists():
            late = lateness_ns(d)
            whole = bool(np.all(late == np.round(late))) and late.size > 0
            # pacing.pace gives integer nanoseconds: kept as int64 (delta-encoded) where they all are.
            column = pa.array(late.astype(np.int64) if whole else late)
            done.append((d / RAW["timing"], d / PARQUET["timing"], pa.table({"lateness_ns": column})))
    staged = []
    try:
        for raw, final, table in done:
            tmp = final.with_name(f".{final.name}.partial")
            staged.append((raw, final, tmp))
            ints = [f.name for f in table.schema if pa.types.is_integer(f.type)]
            pq.write_table(table, tmp, compression="zstd", use_dictionary=False,
                           column_encoding={name: "DELTA_BINARY_PACKED" for name in ints})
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
