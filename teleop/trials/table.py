"""DIR/trials.parquet: one row per participant and condition, appended as each condition ends
(the only pyarrow user of teleop.trials).

Each append rewrites the table whole under a lock (DIR/.trials.lock, so that two participants'
trials may share DIR): written beside it, then renamed over it. A trial killed at any moment leaves
the table as its last finished condition left it, never torn. (participant, condition) is a row's
key: the table holds at most one row of each.

Columns, in this order: HEAD; FIGURES, from the run's metrics.json (null where it has none: a
failed run, a lockstep run's timing); then `task_*`, metrics.json's `task` table flattened (a
nested key joined by `_`, a list as its JSON text), typed from every row's values.
"""

import fcntl
import json
import os
from contextlib import contextmanager
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

TABLE = "trials.parquet"
LOCK = ".trials.lock"
HEAD = (("participant", pa.string()), ("index", pa.int64()), ("position", pa.int64()),   # position: 0 first
        ("condition", pa.string()), ("profile", pa.string()), ("scheme", pa.string()), ("course", pa.string()),
        ("case", pa.string()), ("outcome", pa.string()), ("error", pa.string()),          # error: null if completed
        ("run_dir", pa.string()), ("started", pa.string()), ("wall_s", pa.float64()))     # run_dir: relative to DIR
F, I = pa.float64(), pa.int64()
# column: (its path in metrics.json, type)
FIGURES = {
    "rms_qdot_m": ("rms_qdot_m", F), "rms_zdot_s": ("rms_zdot_s", F), "rms_e_v": ("rms_e_v", F),
    "rms_e_w": ("rms_e_w", F), "path_length_m": ("path_length_m", F), "final_distance_m": ("final_distance_m", F),
    **{f"{d}_{name}": (f"link.{d}.{path}", typ) for d in ("d1", "d2") for name, path, typ in (
        ("delay_ms_mean", "realised.achieved_delay_ms.mean", F),     # the delay its messages were held
        ("delay_ms_p99", "realised.achieved_delay_ms.p99", F),
        ("delay_error_ms_p99", "delay_error_ms.p99", F),             # achieved minus imposed
        ("loss_rate", "realised.loss.rate", F), ("lost", "realised.counts.lost", I),
        ("sent", "sent", I), ("delivered", "delivered", I))},
    **{f"{site}_{name}": (f"{group}.{site}.{path}", typ) for site in ("leader", "follower") for name, group, path, typ in (
        ("safe_stops", "supervision", "safe_stops", I), ("safe_stop_s", "supervision", "time_in_state_s.safe_stop", F),
        ("lateness_ms_p99", "timing", "tick_lateness_ms.p99", F))},   # real time only
}
TASK = "task_"


def _at(metrics: dict, path: str):
    value = metrics
    for key in path.split("."):
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return value


def _flat(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for key, v in value.items():
            _flat(f"{prefix}_{key}", v, out)
    elif isinstance(value, (list, tuple)):
        out[prefix] = json.dumps(value)
    else:
        out[prefix] = value


def figures(metrics: dict) -> dict:
    """A completed run's columns past HEAD: FIGURES and the task's."""
    row = {}
    for column, (path, typ) in FIGURES.items():
        v = _at(metrics, path)
        row[column] = None if v is None else (float(v) if typ == F else int(v))
    task = metrics.get("task")
    if isinstance(task, dict):
        for key, value in task.items():
            _flat(f"{TASK}{key}", value, row)
    return row


def _type(values: list) -> pa.DataType:
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.bool_()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.float64()
    return pa.string()


def _cell(v, typ: pa.DataType):
    if v is None:
        return None
    if typ == pa.float64():
        return float(v)
    return v if typ != pa.string() or isinstance(v, str) else json.dumps(v)


def schema(rows: list[dict]) -> pa.Schema:
    fields = list(HEAD) + [(c, typ) for c, (_, typ) in FIGURES.items()]
    known = {name for name, _ in fields}
    extra = sorted({k for r in rows for k in r if k not in known})
    return pa.schema(fields + [(k, _type([r.get(k) for r in rows])) for k in extra])


def read(out: Path) -> list[dict]:
    """Every row of DIR's table (none if it has no table yet)."""
    path = out / TABLE
    return pq.read_table(path).to_pylist() if path.is_file() else []


@contextmanager
def _locked(out: Path):
    with open(out / LOCK, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def append(out: Path, row: dict) -> list[dict]:
    """Add one row, durable when this returns; every row of the table after it. A row whose
    (participant, condition) is already there is a caller's bug (ValueError)."""
    with _locked(out):
        rows = read(out)
        if any((r["participant"], r["condition"]) == (row["participant"], row["condition"]) for r in rows):
            raise ValueError(f"trials.parquet already has a row of {row['participant']}, {row['condition']}")
        rows.append(row)
        sch = schema(rows)
        table = pa.Table.from_pylist([{f.name: _cell(r.get(f.name), f.type) for f in sch} for r in rows], schema=sch)
        tmp = out / f".{TABLE}.tmp"
        pq.write_table(table, tmp)
        os.replace(tmp, out / TABLE)
    return rows
