"""Reading an .rrd back (tests only): scalars by entity, entity paths, whether the footer is there."""

from pathlib import Path

import numpy as np

from teleop.recording import entities


def read_scalars(path: Path) -> tuple[list[str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(recording ids, {entity: (sim_time [ns] (n,), values (n, k))}) of every series entity
    (entities.COMPONENT: a struct a row, field i series i) in an .rrd, sorted by sim_time. Works
    on a file without footer (a killed process's) too."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a killed process's file: "no footer"
        reader = RrdReader(path)
    ids = [r.recording_id for r in reader.recordings()]
    parts: dict[str, list] = {}
    for chunk in reader.stream():
        batch = chunk.to_record_batch()
        names = batch.schema.names
        if entities.COMPONENT not in names or "sim_time" not in names:
            continue
        t = batch.column("sim_time").cast("int64").to_numpy()
        rows = batch.column(entities.COMPONENT).flatten()   # one struct a row
        v = np.column_stack([rows.field(i).to_numpy(zero_copy_only=False) for i in range(rows.type.num_fields)])
        parts.setdefault(chunk.entity_path, []).append((t, v))
    out = {}
    for entity, ps in parts.items():
        t = np.concatenate([p[0] for p in ps])
        v = np.concatenate([p[1] for p in ps])
        order = np.argsort(t, kind="stable")
        out[entity] = (t[order], v[order])
    return ids, out


def entity_paths(path: Path) -> set[str]:
    """Every entity path in an .rrd."""
    from rerun.chunk import RrdReader

    return {chunk.entity_path for chunk in RrdReader(path).stream()}


def texts(path: Path) -> dict[str, list[tuple[int, str, str]]]:
    """{entity: [(sim_time [ns], text, level)]} of every TextLog line in an .rrd, in file order."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if "TextLog:text" not in batch.schema.names:
            continue
        t = batch.column("sim_time").cast("int64").to_pylist()
        text = batch.column("TextLog:text").flatten().to_pylist()
        names = batch.schema.names
        level = (batch.column("TextLog:level").flatten().to_pylist() if "TextLog:level" in names
                 else [None] * len(text))
        out.setdefault(chunk.entity_path, []).extend(zip(t, text, level))
    return out


def has_footer(path: Path) -> bool:
    """Was the file closed properly (footer and manifest written)?"""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            RrdReader(path).store()
        except (RuntimeError, ValueError):
            return False
    return True
