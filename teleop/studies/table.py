"""DIR/results.parquet, one row per run, written as the runs finish (the only pyarrow user).

Each finished run is first its own small part file, DIR/parts/<run id>.parquet, written to a
temporary name and renamed: a killed study loses at most the runs in flight, never a row it had
received, and never leaves a torn file. Every so often, and at the end, the parts are compacted
into results.parquet (written aside, renamed over the old one, then the parts it holds removed).
Reading takes results.parquet and then the parts, a part replacing a row of the same run id: the
table is whole after a crash at any point of a compaction. A Table reads its directory once (a
resumed study's rows) and keeps every row it appends, so a compaction writes what it holds and
reads nothing back: Test C's compactions read ~100 parts each (and the first imported
pyarrow.dataset), ~0.3 s of the process that schedules the runs while the workers ran them.

Columns: run (the position in the study's product), run_id (hash of the resolved scenario), one
per axis (named as the axis key), the run's metadata (scenario, case, scheme, T1, T2, alpha_m,
alpha_s, seed, duration), one per metric (float64, null where it failed or has no value),
wall_s, worker, error (null for a run that succeeded).
"""

import json
import os
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from teleop.results.outputs import OutputError

RESULTS = "results.parquet"
PARTS = "parts"
DESCRIPTION = "study.json"
METADATA = (("scenario", pa.string()), ("case", pa.string()), ("scheme", pa.string()), ("T1", pa.float64()),
            ("T2", pa.float64()), ("alpha_m", pa.float64()), ("alpha_s", pa.float64()), ("seed", pa.int64()),
            ("duration", pa.float64()))


def _axis_type(values: tuple) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    if all(isinstance(v, str) for v in values):
        return pa.string()
    return pa.string()  # lists (e.g. cases) or mixed kinds: their TOML text


def axis_cell(value, typ: pa.DataType):
    if typ == pa.string() and not isinstance(value, str):
        return json.dumps(value)
    if typ == pa.float64():
        return float(value)
    return value


def schema(axes: dict[str, tuple], metrics: tuple[str, ...]) -> pa.Schema:
    fields = [("run", pa.int64()), ("run_id", pa.string())]
    fields += [(key, _axis_type(values)) for key, values in axes.items()]
    fields += [(name, typ) for name, typ in METADATA if name not in axes]
    fields += [(m, pa.float64()) for m in metrics if m not in axes]
    fields += [("wall_s", pa.float64()), ("worker", pa.string()), ("error", pa.string())]
    return pa.schema(fields)


class Table:
    """The results table of a study directory."""

    def __init__(self, out: Path, schema: pa.Schema, description: dict, resume: bool, force: bool = False,
                 compact_every: int = 50):
        """Checks out (nothing is written until `open`)."""
        self.out, self.schema, self.compact_every = out, schema, compact_every
        self.resume, self.force = resume, force
        self.parts = out / PARTS
        self._description = json.dumps(description, indent=2) + "\n"
        desc_path = out / DESCRIPTION
        if resume:
            if not desc_path.is_file():
                raise OutputError(f"--out {out}: --resume needs a study directory ({DESCRIPTION} not found)")
            if json.loads(desc_path.read_text()) != json.loads(self._description):
                raise OutputError(f"--out {out}: --resume: the directory holds another study ({desc_path} differs; "
                                  f"use a new --out)")
        elif out.exists() and not out.is_dir():
            raise OutputError(f"--out {out}: exists and is not a directory")
        elif out.is_dir() and any(out.iterdir()) and not force:
            raise OutputError(f"--out {out}: directory exists and is not empty (--resume to finish the "
                              f"study in it, --force to replace it)")
        self._pending = 0
        self._rows: dict[str, dict] | None = None   # every row so far, by run id, once read

    def open(self) -> "Table":
        """Create (or, with force, empty) the directory and record the study; resume keeps it."""
        if not self.resume:
            if self.force and self.out.is_dir():
                for path in (self.out / RESULTS, self.out / DESCRIPTION):
                    path.unlink(missing_ok=True)
                for part in self.parts.glob("*.parquet"):
                    part.unlink()
            self.out.mkdir(parents=True, exist_ok=True)
            _write_text(self.out / DESCRIPTION, self._description)
            self._rows = None   # what was read before is gone
        self.parts.mkdir(exist_ok=True)
        return self

    def append(self, row: dict) -> None:
        """One finished run, durable when this returns."""
        rows = self._held()
        table = pa.Table.from_pylist([row], schema=self.schema)
        final = self.parts / f"{row['run_id']}.parquet"
        tmp = final.with_suffix(".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, final)
        rows[row["run_id"]] = table.to_pylist()[0]   # the row as the file holds it
        self._pending += 1
        if self._pending >= self.compact_every:
            self.compact()

    def _held(self) -> dict[str, dict]:
        """Every row so far by run id: the directory's (results.parquet, then the parts over it),
        read the first time, and every row appended since. A file with other columns than the
        table's (one a version with other column names wrote) is refused: its rows would be read
        with those columns empty."""
        if self._rows is None:
            main = self.out / RESULTS
            rows: dict[str, dict] = {}
            for path in ([main] if main.is_file() else []) + sorted(self.parts.glob("*.parquet")):
                held = pq.ParquetFile(path)
                have, want = set(held.schema_arrow.names), set(self.schema.names)
                if have != want:
                    raise OutputError(f"--out {self.out}: {path.name} has columns {sorted(have - want)} where this "
                                      f"study has {sorted(want - have)}: use a new --out")
                for r in held.read().to_pylist():
                    rows[r["run_id"]] = r
            self._rows = rows
        return self._rows

    def read(self) -> pa.Table:
        """Every row so far, in the study's order."""
        ordered = sorted(self._held().values(), key=lambda r: r["run"])
        return pa.Table.from_pylist(ordered, schema=self.schema)

    def finished(self) -> set[str]:
        """Run ids of the runs that succeeded (a failed run is tried again by --resume)."""
        t = self.read()
        return {rid for rid, err in zip(t.column("run_id").to_pylist(), t.column("error").to_pylist()) if err is None}

    def compact(self) -> None:
        rows = self._held()
        table = self.read()
        tmp = self.out / (RESULTS + ".tmp")
        pq.write_table(table, tmp)
        os.replace(tmp, self.out / RESULTS)
        for part in self.parts.glob("*.parquet"):
            if part.stem in rows:   # in the file just written (a part this table never read stays)
                part.unlink()
        self._pending = 0

    def close(self) -> None:
        self.compact()
        try:
            self.parts.rmdir()
        except OSError:
            pass


def read(path: Path) -> list[dict]:
    """The rows of a results.parquet."""
    return pq.read_table(path).to_pylist()


def _write_text(path: Path, text: str) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
