"""Reading an .rrd back (tests only): scalars by entity, entity paths, text logs, the blueprint's
plots, whether the footer is there."""

from collections import defaultdict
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


def plots(rrd: Path) -> dict[str, list[tuple[str, str, str, str]]]:
    """Each time-series view of the recording's blueprint: {its name: [(entity in its contents,
    entity the series reads, the struct field it reads, the series' name)]}."""
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    (store,) = reader.blueprints()
    views, contents, lines = {}, {}, defaultdict(dict)
    for chunk in reader.stream(store=store):
        batch, path = chunk.to_record_batch(), chunk.entity_path
        cols = {n: batch.column(n).to_pylist()[-1] for n in batch.schema.names if ":" in n}
        view = path.split("/")[2] if path.startswith("/view/") else None
        if cols.get("ViewBlueprint:class_identifier") == ["TimeSeries"]:
            views[view] = cols["ViewBlueprint:display_name"][0]
        if "ViewContents:query" in cols:
            contents[view] = cols["ViewContents:query"]
        if "/visualizers/" in path:   # /view/V/ViewContents/overrides/<entity>/visualizers/<id>
            entity = path.split("/overrides", 1)[1].split("/visualizers/")[0]
            lines[view].setdefault(path, {"entity": entity}).update(cols)
    out = {}
    for view, name in views.items():
        out[name] = []
        for line in lines[view].values():
            (mapping,) = line["VisualizerInstruction:component_map"]
            assert mapping["target"] == "Scalars:scalars" and mapping["source_component"] == entities.COMPONENT, (name, mapping)
            in_view = line["entity"] if line["entity"] in contents[view] else None
            out[name].append((in_view, line["entity"], mapping["selector"].lstrip("."), line["SeriesLines:names"][0]))
    return out
