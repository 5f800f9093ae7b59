"""A networked run's rows, read in bounded chunks, and its trajectory.npz written array by array.

Each site's DIR/<site>/rows.f64 is row-major (one tick's row after another, as the site appends
them); the trajectory's arrays are its columns. `RowFiles` transposes each file once, CHUNK_ROWS
rows at a time, into a column-major file beside it (DIR/<site>/.columns.f64, removed when it is
closed), so that every array is a contiguous range of one file. The metrics read it chunk by
chunk (teleop/results/metrics.py: the same chunks as the in-process run's, the same numbers),
and `write_npz` copies each array into its trajectory.npz member chunk by chunk: the assembly
holds a few chunks whatever the run's length, and the file is np.savez's (np.load reads it).
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np

from teleop.results import trajectory
from teleop.results.metrics import CHUNK_ROWS

SITES = ("leader", "follower")
COLUMNS_FILE = ".columns.f64"
FIGURE_ROWS = 50_000   # the figures draw at most this many rows of a run (evenly spaced): a PNG
                       # 900 px wide shows no more, and they stay small whatever the run's length


class RowFiles:
    """Both sites' rows of a run, aligned on their common ticks: n, read(a, b, names), take(name,
    idx) (the chunk source of teleop/results/metrics.py) and names (t, then the sites' arrays:
    a width-1 array is 1-D, as in trajectory.split). A context manager:
    the column files are made on entry and removed on exit."""

    def __init__(self, stage: Path, scheme, period_ns: int, chunk_rows: int = CHUNK_ROWS):
        self.stage, self.period_s, self.chunk_rows = stage, period_ns * 1e-9, chunk_rows
        self.width = {site: trajectory.width(scheme, site) for site in SITES}
        self.where: dict[str, tuple[str | None, int, int]] = {"t": (None, 0, 1)}   # name -> (site, column, width)
        for site in SITES:
            i = 0
            for name, w in trajectory.columns(scheme, site):
                self.where[name] = (site, i, w)
                i += w
        self.names = tuple(self.where)
        self.n = min((stage / site / "rows.f64").stat().st_size // (8 * self.width[site]) for site in SITES)
        self.chunks_read = 0   # chunks of rows.f64 transposed (what a test counts)
        self._maps: dict[str, np.memmap] = {}

    def __enter__(self) -> RowFiles:
        for site in SITES:
            self._transpose(site)
        return self

    def __exit__(self, *exc) -> None:
        self._maps.clear()
        for site in SITES:
            (self.stage / site / COLUMNS_FILE).unlink(missing_ok=True)

    def _transpose(self, site: str) -> None:
        w, n = self.width[site], self.n
        with open(self.stage / site / "rows.f64", "rb") as rows, open(self.stage / site / COLUMNS_FILE, "wb") as cols:
            cols.truncate(8 * w * n)
            for a in range(0, n, self.chunk_rows):
                block = np.fromfile(rows, dtype=np.float64, count=(min(n, a + self.chunk_rows) - a) * w).reshape(-1, w)
                for c in range(w):
                    cols.seek(8 * (c * n + a))
                    cols.write(np.ascontiguousarray(block[:, c]).tobytes())
                self.chunks_read += 1

    def column(self, site: str, c: int, a: int, b: int) -> np.ndarray:
        """Column c of a site's rows a..b-1."""
        with open(self.stage / site / COLUMNS_FILE, "rb") as fh:
            return np.fromfile(fh, dtype=np.float64, count=b - a, offset=8 * (c * self.n + a))

    def read(self, a: int, b: int, names) -> dict[str, np.ndarray]:
        out = {}
        for name in names:
            site, i, w = self.where[name]
            if site is None:
                out[name] = np.arange(a, b) * self.period_s   # as trajectory.assemble's t
            elif w == 1:
                out[name] = self.column(site, i, a, b)
            else:
                block = np.empty((b - a, w), order="F")
                for k in range(w):
                    block[:, k] = self.column(site, i + k, a, b)
                out[name] = block
        return out

    def take(self, name: str, idx: np.ndarray) -> np.ndarray:
        """The rows idx of an array (read from the column file where they lie, not whole)."""
        site, i, w = self.where[name]
        if site not in self._maps:
            self._maps[site] = np.memmap(self.stage / site / COLUMNS_FILE, dtype=np.float64, mode="r")
        m = self._maps[site]
        got = np.stack([m[(i + k) * self.n + idx] for k in range(w)], axis=-1)
        return got[..., 0] if w == 1 else got

    def decimated(self, stride: int, names=None) -> dict[str, np.ndarray]:
        """Every stride-th row (0, stride, ...) of the arrays `names` (default all), in memory."""
        return {name: np.arange(0, self.n, stride) * self.period_s if self.where[name][0] is None
                else self._strided(name, stride) for name in (names or self.names)}

    def _strided(self, name: str, stride: int) -> np.ndarray:
        site, i, w = self.where[name]
        cols = [np.concatenate([self.column(site, i + k, a, min(self.n, a + self.chunk_rows))[(-a) % stride::stride]
                                for a in range(0, self.n, self.chunk_rows)]) if self.n else np.empty(0)
                for k in range(w)]
        return cols[0] if w == 1 else np.stack(cols, axis=1)


def figure_stride(n: int) -> int:
    return max(1, math.ceil(n / FIGURE_ROWS))


def write_npz(path: Path, rows: RowFiles, names, stride: int = 1) -> None:
    """trajectory.npz of the arrays `names`, every stride-th row, deflated at level 1 (as
    teleop.results.outputs.write_npz writes a trajectory: each array column-major), each member
    written chunk by chunk."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=1) as zf:
        for name in names:
            site, i, w = rows.where[name]
            n_out = len(range(0, rows.n, stride))
            header = {"descr": np.lib.format.dtype_to_descr(np.dtype(np.float64)), "fortran_order": w > 1,
                      "shape": (n_out,) if w == 1 else (n_out, w)}
            with zf.open(f"{name}.npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array_header_1_0(fh, header)
                for k in range(w):
                    for a in range(0, rows.n, rows.chunk_rows):
                        b = min(rows.n, a + rows.chunk_rows)
                        part = (np.arange(a, b) * rows.period_s if site is None
                                else rows.column(site, i + k, a, b))[(-a) % stride::stride]
                        fh.write(part.tobytes())
