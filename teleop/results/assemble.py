"""A run's results from its processes' outputs: metrics.json, trajectory.npz and the figures.

The processes of a networked run (the proxy and the two sites, started by `teleop launch` or by
Docker Compose) each leave their own outputs in DIR/leader, DIR/follower and DIR/netem: rows.f64,
arrivals.i64, timing.f64 (teleop/results/sitefiles.py), events.jsonl, meta.json. This module joins
them into the run's metrics (the simulation's keys plus `link`, `timing` and `processes`) and its
aligned trajectory, at the run's record level (teleop/results/record.py). The rows are read and
written chunk by chunk (teleop/results/rowfiles.py): the assembly's memory does not grow with the
run's length.
"""

from __future__ import annotations

import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from netem import messagelog
from teleop.config import system
from teleop.errors import UserError
from teleop.link import supervision
from teleop.operator.report import operator_metrics
from teleop.results import realised, record, rowfiles, sitefiles
from teleop.results.metrics import CHUNK_ROWS, channel_metrics, figure8, supervision_metrics
from teleop.results.task import task_metrics
from teleop.results.outputs import write_json
from teleop.results.report import run_metadata


def _percentiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


def epochs(stage: Path, rs: system.RunSpec, ls: system.LinkSetup, direction: str) -> list[tuple[float, int, object]]:
    """The direction's epochs as the proxy (and each of its restarts) recorded them in
    DIR/netem*/epochs.jsonl: (from [s], epoch, delay profile), by time, each from its first
    message; an epoch 0 has the starting profile. Empty without a proxy."""
    from netem.profiles import ProfileError, parse

    found = []
    for path in sorted(stage.glob("netem*/epochs.jsonl")):
        for line in path.read_text().splitlines():
            e = json.loads(line)
            if e["direction"] != direction:
                continue
            try:   # (a trace's file is read again, from here)
                prof = ls.delay(direction) if e["epoch"] == 0 else parse(e["profile"], direction, rs.duration_s)
            except ProfileError as exc:
                raise ProfileError(f"{path}: epoch {e['epoch']} of {direction}: {exc}") from None
            found.append((e["from_t_ns"] * 1e-9, e["epoch"], prof))
    found.sort(key=lambda e: e[0])
    return [(0.0, *found[0][1:]), *found[1:]] if found else []


def link_metrics(stage: Path, direct: bool, rs: system.RunSpec, clock: str) -> tuple[dict, dict]:
    """Per direction: counts, the delay error, Assumption 3 (over the epochs of a link changed at
    runtime: system.assumption3_over_epochs) and the realised link (teleop/results/realised.py);
    and the series of the link figure."""
    out = {}
    ls = system.link(rs)
    a3 = system.assumption3(rs, ls)
    log = None if direct else realised.read_proxy_log(stage)
    series = {}
    for direction, receiver, sender in (("d1", "leader", "follower"), ("d2", "follower", "leader")):
        rmeta = json.loads((stage / receiver / "meta.json").read_text())
        smeta = json.loads((stage / sender / "meta.json").read_text())
        rows, chunks = sitefiles.arrival_chunks(stage / receiver)
        sample = realised.Sample(rows)   # bounded: the per-message arrays of one direction at a time
        first = 0
        for chunk in chunks:
            realised.take_arrivals(sample, first, chunk, rs, clock)
            first += len(chunk)
        changed = epochs(stage, rs, ls, direction)
        if len(changed) > 1:   # the link changed while the run went on: each profile over its own time
            a3[direction] = system.assumption3_over_epochs(rs, direction, changed)
        out[direction] = {"sent": smeta["sent"], "delivered": rmeta["delivered"],
                          "dropped": rmeta["drop_notices"] if not direct else 0,
                          "rejected": rmeta["rejected"] + rmeta["stale"],
                          "delay_error_ms": sample.exact(_percentiles(sample.values("error_ms")), "error_ms"),
                          "assumption3": a3[direction], "realised": None}
        if log is not None:
            out[direction]["realised"], full = realised.networked(rs, ls, direction, log.pop(direction), sample, rmeta)
            # the figure's: at most FIGURE_ROWS messages, evenly spaced (as the run figures' rows)
            series[direction] = tuple(a[::rowfiles.figure_stride(len(a))].copy() for a in full)
        del sample
    return out, series


def timing_metrics(stage: Path, period_s: float) -> dict:
    out = {}
    for site in ("leader", "follower"):
        meta = json.loads((stage / site / "meta.json").read_text())
        ticks, chunks = sitefiles.lateness_chunks(stage / site)
        sample, first, overruns = realised.Sample(ticks), 0, 0
        for chunk in chunks:
            late_ms = chunk * 1e-6
            sample.take(first + np.arange(len(chunk)), late_ms=late_ms)
            overruns += int(np.sum(late_ms > period_s * 1e3))
            first += len(chunk)
        out[site] = {"tick_lateness_ms": sample.exact(_percentiles(sample.values("late_ms")), "late_ms"),
                     "overruns": overruns,
                     "drift_ms": None if meta["drift_ns"] is None else meta["drift_ns"] * 1e-6,
                     "scheduling": meta.get("scheduling", "normal")}
    return out


def assemble(stage: Path, rs: system.RunSpec, clock: str, direct: bool, processes: dict[str, dict],
             wall_s: float | None, level: str = "full", chunk_rows: int = CHUNK_ROWS) -> dict:
    """metrics.json, and at the record level `level` trajectory.npz and the figures, of the run whose
    processes wrote their outputs in stage/leader, stage/follower (and stage/netem). processes:
    name -> {exit, cpu_s, max_rss_mb} (None where unknown, as when the processes ran elsewhere: see
    assemble_dir). chunk_rows: the rows read at a time (the metrics' chunks are CHUNK_ROWS whatever it is)."""
    events = supervision.ordered([json.loads(line) for site in ("leader", "follower")
                                  for line in (stage / site / "events.jsonl").read_text().splitlines()])
    link, series = link_metrics(stage, direct, rs, clock)
    period_s = rs.period_ns * 1e-9
    with rowfiles.RowFiles(stage, rs.laws, rs.period_ns, chunk_rows) as rows:
        metrics = {**run_metadata(rs), **figure8(rows, rs.scenario.coupling.k_g),
                   **channel_metrics(rows, rs.scenario.coupling.k_g, period_s),
                   **task_metrics(rows, rs.scenario.task, period_s),
                   "events": [{k: e[k] for k in ("t", "site", "from", "to", "reason")} for e in events],
                   "supervision": supervision_metrics(rows, period_s, truth_known=clock == "lockstep"),
                   "clock": clock,
                   "direct": direct, "wall_s": wall_s,
                   "link": link,
                   "timing": timing_metrics(stage, period_s) if clock == "realtime" else None,
                   "operator": operator_metrics(stage / "leader", period_s),
                   "processes": processes, "record": level}
        write_json(stage / "metrics.json", metrics)
        if level == "summary":
            return metrics
        # The trajectory is compressed (its disk: docs/performance.md), on a thread while the
        # figures render (zlib releases the GIL).
        from teleop.results import figures

        title = f"{rs.scenario.name} {rs.case} scheme {rs.scheme} ({clock})"
        names = record.signals(level, rows.names)
        with ThreadPoolExecutor(max_workers=1) as pool:
            written = pool.submit(rowfiles.write_npz, stage / "trajectory.npz", rows, names,
                                  record.stride(level, rs.period_ns))
            figures.run_figures(rows.decimated(rowfiles.figure_stride(rows.n)), stage, title, rs.scenario.coupling.k_g)
            if series:
                figures.link_figure(series, stage / "link.png", title)
            written.result()   # (raises what the writer raised)
    return metrics


def keep_as_parquet(run_dir: Path, direct: bool) -> list[str]:
    """The proxy's CSV log and the sites' raw arrivals and timing in run_dir replaced by Parquet
    tables (netem/messagelog.py, teleop/results/sitefiles.py), both converted at once, each in its
    own child process (the readers here take either form). What stays as it was, and why: empty
    when everything converted."""
    log_dir = run_dir / "netem"
    with ThreadPoolExecutor(max_workers=2) as pool:
        log = pool.submit(messagelog.to_parquet, log_dir) if not direct and messagelog.csv_parts(log_dir) else None
        sites = pool.submit(sitefiles.to_parquet, run_dir)
        kept = [(what, job.result()) for what, job in (("the message log stays CSV", log),
                                                       ("the sites' arrivals and timing stay raw", sites)) if job]
    return [f"{what} ({why})" for what, why in kept if why is not None]


class AssembleError(UserError):
    """A run directory that cannot be assembled (a site's meta.json missing, or the sites disagree)."""


def assemble_dir(run_dir: Path, scenario_path: Path | None = None) -> tuple[dict, list[str]]:
    """Assemble, in place, a run whose processes ran elsewhere (Docker Compose, two hosts) and left
    their outputs in run_dir/leader, run_dir/follower (and run_dir/netem).

    The run is rebuilt from the sites' meta.json ("spec"), which must agree; `scenario_path`
    overrides the scenario file they name (relative to their working directory). CPU and memory
    figures are null: nobody measured them here. Returns the metrics and what makes the run
    incomplete (a site that did not complete, or fewer rows than ticks); empty when it is whole.
    """
    from teleop.config import scenario

    metas = {}
    for site in ("leader", "follower"):
        path = run_dir / site / "meta.json"
        try:
            metas[site] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise AssembleError(f"{path}: {exc}") from None
        if "spec" not in metas[site]:
            raise AssembleError(f"{path}: no 'spec' (written by an older site)")
    for key in ("spec", "run_id", "clock"):
        if metas["leader"][key] != metas["follower"][key]:
            raise AssembleError(f"the sites ran different runs: {key} {metas['leader'][key]!r} (leader) "
                                f"vs {metas['follower'][key]!r} (follower)")
    missing = [site for site in ("leader", "follower") if not (run_dir / site / "rows.f64").exists()]
    if missing:
        done = " (teleop launch assembled it and removed them: trajectory.npz holds the rows)" \
            if (run_dir / "trajectory.npz").exists() else ""
        raise AssembleError(f"{run_dir}: no rows.f64 in {' and '.join(missing)}{done}")
    spec, clock = metas["leader"]["spec"], metas["leader"]["clock"]
    sc = scenario.load(scenario_path or Path(spec["scenario"]), spec["overrides"])
    rs = system.spec(sc, spec["case"], spec["scheme"], spec["seed"], spec["duration_s"])
    names = ("leader", "follower") if spec["direct"] else ("netem", "leader", "follower")
    processes = {name: {"exit": None, "cpu_s": None, "max_rss_mb": None,
                        "outcome": metas[name]["outcome"] if name in metas else None} for name in names}
    metrics = assemble(run_dir, rs, clock, spec["direct"], processes, None, metas["leader"].get("record", "full"))
    problems = [f"{site}: {m['outcome']}, {m['rows']} of {rs.n_ticks} ticks" for site, m in metas.items()
                if m["outcome"] != "completed" or m["rows"] != rs.n_ticks]
    return metrics, problems


