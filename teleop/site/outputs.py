"""What a site writes while it runs: the row files (rows.f64, arrivals.i64, timing.f64), streamed
in blocks of FLUSH_ROWS so memory stays flat however long the run; the link events (events.jsonl);
the Rerun recording; and, on close, meta.json with the counts and what the bounded queues refused."""

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop import recording
from teleop.link import supervision as sv
from teleop.net import process, wire
from teleop.results import record, trajectory
from teleop.site.config import SiteConfig
from teleop.site.sites import Site

FLUSH_ROWS = 1000   # rows a recorder buffers before it appends them to its file


@dataclass
class Counters:
    sent: int = 0
    delivered: int = 0
    drop_notices: int = 0
    stale: int = 0                 # sequence numbers beyond the run
    duplicated: int = 0            # a sequence number received again (netem duplicate=, or a replay): ignored
    reordered: int = 0             # delivered after a newer one: not used (the sample held never moves back)


def recorded_s(rows: Path, width: int, period_s: float) -> float:
    """Run time a site has recorded so far in its rows.f64 (`width` float64 per tick, flushed
    every FLUSH_ROWS ticks); 0 before the file exists."""
    try:
        return rows.stat().st_size / (8 * width) * period_s
    except FileNotFoundError:
        return 0.0


class Recorder:
    """Rows appended to DIR/rows.f64 in blocks: a bounded buffer, a file that grows.

    sink(first, block, wall_ns), if given, also receives each flushed block (n, width), the index
    of its first row and the wall clock [ns] at which each row was committed (n,); step(), if
    given, runs once per row (the sink's share of work in each tick)."""

    def __init__(self, path: Path, buf: np.ndarray, sink=None, step=None):
        self.fh = open(path, "wb")
        self.buf = buf   # (FLUSH_ROWS, width): written row-major whatever its order
        self.n = 0
        self.total = 0
        self.sink, self.step = sink, step
        self.wall_ns = np.empty(FLUSH_ROWS, dtype=np.int64) if sink is not None else None

    def row(self) -> np.ndarray:
        return self.buf[self.n]

    def commit(self):
        with process.SIGTERM_HELD:   # a row counted and a chunk sent whole, or neither begun
            if self.sink is not None:
                self.wall_ns[self.n] = time.time_ns()
                if self.step is not None:
                    self.step()
            self.n += 1
            self.total += 1
            if self.n == FLUSH_ROWS:
                self.flush()

    def flush(self):
        with process.SIGTERM_HELD:   # the rows go to the file and to the sink both, or neither
            n, self.n = self.n, 0
            self.fh.write(self.buf[:n].tobytes())
            self.fh.flush()
            if self.sink is not None and n:
                self.sink(self.total - n, self.buf[:n], self.wall_ns[:n])

    def close(self):
        self.flush()
        self.fh.close()



class Outputs:
    """What a site writes while it runs (DIR/rows.f64, arrivals.i64, timing.f64, events.jsonl and
    the Rerun recording) and, on close, DIR/meta.json."""

    def __init__(self, cfg: SiteConfig, rs, site: Site):
        cfg.out.mkdir(parents=True, exist_ok=True)
        self.rec = (recording.open_recording(cfg.rerun, cfg.run_id, cfg.out, cfg.site,
                                             blueprint=rs.laws if cfg.site == "leader" else None,
                                             kind="direct" if cfg.direct else cfg.clock,
                                             operator=site.hands is not None)
                    if cfg.record != "summary" else None)
        self.sitelog = sitelog = (recording.SiteLog(self.rec, cfg.site, site.columns, recording.Geometry.of(rs),
                                                    rs.period_ns, record.stride(cfg.record, rs.period_ns))
                                  if self.rec else None)
        # A row is the exchange's, as in-process (trajectory.records: one compiled exchange for both)
        self.rows = Recorder(cfg.out / "rows.f64", trajectory.records(FLUSH_ROWS, site.width),
                              sink=sitelog and sitelog.rows, step=sitelog and sitelog.step)
        # seq, send wall, receive wall, imposed delay [ns]
        self.arrivals = Recorder(cfg.out / "arrivals.i64", np.empty((FLUSH_ROWS, 4), np.int64))
        self.timing = Recorder(cfg.out / "timing.f64", np.empty((FLUSH_ROWS, 1)))   # real time: each tick's lateness [ns]
        self.events = Events(cfg.out / "events.jsonl", cfg.site)
        self.events.rerun = sitelog
        if sitelog and site.hands is not None:   # the leader's operator stream, block by block
            site.hands.writer.sink = sitelog.operator

    def close(self, cfg: SiteConfig, rs, site: Site, outcome: str, counters: Counters, rejects, meta: dict) -> None:
        self.rows.close()
        if self.rec is not None:
            self.sitelog.drain()   # the link events still queued come before the outcome
            self.rec.event(self.rows.total * rs.period_ns * 1e-9, time.time_ns(), cfg.site, f"{cfg.site}: {outcome}")
            self.rec.close()
        self.arrivals.close()
        self.events.close()
        self.timing.close()
        meta = {"site": cfg.site, "run_id": cfg.run_id, "clock": cfg.clock, "outcome": outcome,
                "rows": self.rows.total, "width": site.width, "sent": counters.sent,
                "delivered": counters.delivered, "drop_notices": counters.drop_notices,
                "stale": counters.stale, "duplicated": counters.duplicated, "reordered": counters.reordered,
                "rejected": rejects.rejected, "rejected_by_reason": rejects.counts(),
                "lost_by_gap": int(sv.lost_count(site.sup)), "link_state": sv.STATES[int(sv.link_state(site.sup))],
                "record": cfg.record, **meta,
                # What the run was, so that `teleop assemble DIR` can rebuild it from the outputs alone.
                "spec": {"scenario": str(cfg.scenario), "overrides": list(cfg.overrides), "case": rs.case,
                         "scheme": rs.scheme, "seed": rs.seed, "duration_s": rs.duration_s, "direct": cfg.direct}}
        (cfg.out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")



class Events:
    """Link-state transitions: appended to DIR/events.jsonl as they happen (flushed, so the
    launcher can print them live), published on the site's status key, alerts on stderr."""

    def __init__(self, path: Path, site: str):
        self.fh = open(path, "w")
        self.site = site
        self.status = None
        self.rerun: recording.SiteLog | None = None   # its events go into the recording

    def add(self, t: float, ev: np.ndarray) -> None:
        e = {**sv.event(t, self.site, ev), "wall_ns": time.time_ns()}
        self.fh.write(json.dumps(e) + "\n")
        self.fh.flush()
        if self.rerun is not None:
            self.rerun.event(e)   # sent at a later tick (recording.SiteLog)
        if self.status is not None:
            self.status.put(wire.encode_obj({"kind": "link", **e}))
        if e["to"] == "safe_stop":
            what = "robot stopping" if self.site == "follower" else "ALERT operator: follower out of reach, device held"
            print(f"{self.site}: link down at t = {t:.3f} s ({e['reason']}): {what}", file=sys.stderr, flush=True)
        elif e["to"] == "ok" and e["from"] == "recovering":
            print(f"{self.site}: link recovered at t = {t:.3f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        self.fh.close()



