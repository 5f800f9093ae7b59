"""A whole run into a recording (`teleop simulate`: the same SiteLog code as the networked sites)
and the merge of the processes' files (`teleop launch`)."""

import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np

from teleop.recording import entities
from teleop.recording.sink import RerunSink, warn
from teleop.recording.sitelog import Geometry, SiteLog
from teleop.recording.stream import Recording, open_recording
from teleop.results import trajectory


def record_run(rec: Recording, rs, traj: dict[str, np.ndarray], events=(), block_rows: int = 10_000) -> None:
    """Log a finished in-process run: both sites' columns (the same SiteLog code as the
    networked sites, in blocks of block_rows) and its link events."""
    geo = Geometry.of(rs)
    for site in ("leader", "follower"):
        spec = trajectory.columns(rs.laws, site)
        log = SiteLog(rec, site, spec, geo, rs.period_ns)
        n = len(traj["t"])
        for first in range(0, n, block_rows):
            log.columns(first, {name: traj[name][first:first + block_rows] for name, _ in spec})
    for e in events:
        rec.link_event(e)


def record_link(rec: Recording, series: dict) -> None:
    """/link/<d>/delay: the imposed and the achieved delay [s] of each message received, at its send
    time (teleop/results/realised.py's series; the link figure's data)."""
    for d, (t_s, imposed_s, achieved_s) in sorted(series.items()):
        times = rec._times(np.round(np.asarray(t_s) * 1e9).astype(np.int64), None)
        rec.guard(rec.series, entities.link_path(d), times, np.column_stack([imposed_s, achieved_s]), entities.LINK_SERIES)


def record_simulation(sink: RerunSink, rs, traj: dict[str, np.ndarray], events, out_dir: Path,
                      link: dict | None = None) -> None:
    """`teleop simulate --rerun ...`: the finished run into its own recording (run id made here),
    with the link's imposed and achieved delays when given (record_link)."""
    run_id = f"simulate-{os.getpid()}-{time.time_ns() % 10**9}"
    rec = open_recording(sink, run_id, out_dir, "simulate", blueprint=rs.laws, kind="simulate")
    if rec is not None:
        record_run(rec, rs, traj, events)
        if link:
            record_link(rec, link)
        rec.close()


def rerun_cli() -> str | None:
    """The `rerun` executable shipped in the rerun-sdk wheel."""
    try:
        import rerun_cli
    except ImportError:
        return shutil.which("rerun")
    exe = Path(rerun_cli.__file__).parent / "rerun"
    return str(exe) if exe.exists() else shutil.which("rerun")


def merge(parts: list[Path], out: Path) -> bool:
    """Merge the processes' files into one (`rerun rrd optimize`: same application and recording id,
    so one recording; blueprint kept; small chunks, such as the link events' of a run whose link
    came and went, compacted: a 100 s real-time recording with 3 700 events 66.6 -> 59.7 MB).
    False (warned) if nothing to merge or the merge failed."""
    parts = [p for p in parts if p.exists() and p.stat().st_size > 0]
    exe = rerun_cli()
    if not parts or exe is None:
        return False
    res = subprocess.run([exe, "rrd", "optimize", *map(str, parts), "-o", str(out)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "RERUN_APP_ONLY": "true"})
    if res.returncode != 0:
        tail = res.stderr.strip().splitlines()[-1:] or [""]
        warn("launch", f"rerun rrd optimize failed ({tail[0]}); the per-process recordings are kept")
        out.unlink(missing_ok=True)
        return False
    return True
