"""One process's stream into the run's recording: Arrow columns sent as chunks (`send_columns`),
events, and a close that always writes the file's footer. Nothing here raises into a control loop:
a failure warns once and turns the recording off."""

from pathlib import Path

import numpy as np

from teleop.recording import entities
from teleop.recording.blueprint import make_blueprint
from teleop.recording.sink import APP_ID, FILE_NAME, RerunSink, resolve, warn

CLOSE_TIMEOUT_S = 2.0       # longest wait for the last data to reach a viewer at the end


def offsets(n: int, k: int) -> np.ndarray:
    """Row offsets of n rows of k instances each."""
    return np.arange(0, n * k + 1, k, dtype=np.int32)


class _ArrowBatch:
    """A ready Arrow array as a rerun ComponentBatchLike (the protocol: as_arrow_array)."""

    def __init__(self, array):
        self.array = array

    def as_arrow_array(self):
        return self.array


class Recording:
    """One process's stream into the run's recording. Every method is safe to call from the
    control loop: errors warn once and disable the recording."""

    def __init__(self, stream, who: str, path: Path | None):
        import pyarrow
        import rerun as rr

        self.rr, self.pa = rr, pyarrow
        self.stream = stream
        self.who = who
        self.path = path
        self.ok = True
        self.logs: list = []    # SiteLogs whose queued blocks close() sends
        self._desc = rr.ComponentDescriptor(entities.COMPONENT, archetype=entities.ARCHETYPE)
        self._text, self._level = rr.TextLog.descriptor_text(), rr.TextLog.descriptor_level()

    # Low level: one chunk per call.
    def _times(self, t_ns: np.ndarray, wall_ns: np.ndarray | None) -> list:
        rr = self.rr
        cols = [rr.TimeColumn("sim_time", duration=np.asarray(t_ns, dtype=np.int64).view("timedelta64[ns]"))]
        if wall_ns is not None:
            cols.append(rr.TimeColumn("wall_time", timestamp=np.asarray(wall_ns, dtype=np.int64).view("datetime64[ns]")))
        return cols

    def warm_up(self) -> None:
        """Build (and drop) the columns a block of rows and an event send: the first use of
        Rerun's and Arrow's builders cost ~20 ms on a loaded host, which a control loop must not
        pay in a tick (SiteLog calls this before the loop)."""
        one = np.zeros(1, dtype=np.int64)
        self._times(one, one)
        self.rr.ComponentColumn(self._text, _ArrowBatch(self.pa.array([""], self.pa.string())), offsets=offsets(1, 1))
        self.rr.ComponentColumn(self._desc, _ArrowBatch(self.struct(np.zeros((1, 1)), ("x",))), offsets=offsets(1, 1))

    def struct(self, values: np.ndarray, fields) -> object:
        """(n, k) → n structs of k float64 fields (an Arrow StructArray), field fields[i] holding
        column i. ~0.4 ms for 1000 rows of 70 (a loaded host), as much as sending it: a site
        builds in one tick and sends in the next (SiteLog._sends)."""
        columns = np.ascontiguousarray(np.asarray(values, dtype=np.float64).reshape(len(values), -1).T)
        return self.pa.StructArray.from_arrays([self.pa.array(c) for c in columns], names=list(fields))

    def send_series(self, path: str, times: list, rows) -> None:
        """One chunk of rows (a `struct`) as the entity's series (entities.COMPONENT)."""
        self.send(path, times, [(self._desc, rows, offsets(len(rows), 1))])

    def series(self, path: str, times: list, values: np.ndarray, fields) -> None:
        """values (n, k): k series of one entity, as one struct a row (entities.COMPONENT) whose
        field fields[i] holds series i."""
        self.send_series(path, times, self.struct(values, fields))

    def send(self, path: str, times: list, parts) -> None:
        """One chunk: parts = [(component descriptor, Arrow array of all instances, row offsets)].
        Arrow arrays built here directly: the archetypes' own column builders cost ~0.1-0.6 ms
        per call, more than the data."""
        cols = [self.rr.ComponentColumn(d, _ArrowBatch(a), offsets=o) for d, a, o in parts]
        self.stream.send_columns(path, indexes=times, columns=cols)

    def points(self, xyz: np.ndarray):
        """(m, dim) float → a Position/Vector Arrow array (fixed_size_list<float32 not null>[dim])."""
        pa, dim = self.pa, xyz.shape[1]
        flat = pa.array(np.ascontiguousarray(xyz, dtype=np.float32).ravel())
        return pa.FixedSizeListArray.from_arrays(flat, type=pa.list_(pa.field("item", pa.float32(), nullable=False), dim))

    def strips(self, pts: np.ndarray):
        """(n, k, dim): n line strips of k points each → a LineStrip Arrow array."""
        pa = self.pa
        n, k, dim = pts.shape
        inner = self.points(pts.reshape(n * k, dim))
        return pa.ListArray.from_arrays(pa.array(np.arange(0, n * k + 1, k, dtype=np.int32)), inner,
                                        type=pa.list_(pa.field("item", inner.type, nullable=False)))

    def columns(self, path: str, times: list, columns) -> None:
        self.stream.send_columns(path, indexes=times, columns=columns)

    def static(self, path: str, archetype) -> None:
        self.stream.log(path, archetype, static=True)

    def guard(self, fn, *args) -> None:
        """Run fn(*args); on any error warn once and stop recording (never raise into a loop)."""
        if not self.ok:
            return
        try:
            fn(*args)
        except Exception as exc:
            self.ok = False
            warn(self.who, f"Rerun recording stopped: {type(exc).__name__}: {exc}")

    def event(self, t_sim: float, wall_ns: int | None, site: str, text: str, level: str = "INFO") -> None:
        """A line in /<site>/events at simulation time t_sim [s] (and wall time, if given). Its
        columns are Arrow arrays built here (as `send` does): TextLog's own builder cost a site's
        tick 27 ms the first time and ~0.4 ms after, on a loaded host (docs/performance.md)."""
        def send():
            t_ns = np.array([round(t_sim * 1e9)], dtype=np.int64)
            times = self._times(t_ns, None if wall_ns is None else np.array([wall_ns], dtype=np.int64))
            one = offsets(1, 1)
            self.send(f"/{site}/events", times, [(self._text, self.pa.array([text], self.pa.string()), one),
                                                 (self._level, self.pa.array([level], self.pa.string()), one)])
        self.guard(send)

    def link_event(self, e: dict) -> None:
        """A link monitor transition (teleop.link.supervision.event: t, site, from, to, reason; wall_ns
        if known)."""
        self.event(e["t"], e.get("wall_ns"), e["site"], f"link {e['from']} → {e['to']} ({e['reason']})",
                   "WARN" if e["to"] == "safe_stop" else "INFO")

    def close(self) -> None:
        """Send what is queued, flush (bounded wait) and close the sinks: the file gets its
        footer (also when a SIGTERM's SystemExit interrupts the sending)."""
        try:
            for log in self.logs:
                log.drain()
        finally:
            try:
                if self.ok:
                    self.stream.flush(timeout_sec=CLOSE_TIMEOUT_S)
            except Exception as exc:  # a viewer that went away: the data is lost, not the run
                warn(self.who, f"Rerun flush at exit: {exc}")
            try:
                self.stream.disconnect()
            except Exception as exc:
                warn(self.who, f"Rerun close: {exc}")


def open_recording(sink: RerunSink, run_id: str, save_dir: Path | None, who: str,
                   blueprint=None, kind: str = "realtime", operator: bool = False) -> Recording | None:
    """The process's stream into the run's recording (None when off). save_dir: where `save`
    (and the fallbacks) write FILE_NAME; blueprint: the run's scheme (teleop.schemes.Scheme) to
    also send the run's layout (one process does), or None; kind: what the run records of its
    link (entities.RUN_KINDS), for the layout's delay plot; operator: the layout shows the
    operator's panels (a run with a live source)."""
    path = None if save_dir is None else Path(save_dir) / FILE_NAME
    sink = resolve(sink, who, None if path is None else str(path))
    if sink.mode == "off":
        return None
    import rerun as rr

    stream = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=blueprint is not None)
    bp = (make_blueprint(blueprint, live=sink.mode != "save", kind=kind, operator=operator)
          if blueprint is not None else None)
    try:
        if sink.mode == "save":
            path.parent.mkdir(parents=True, exist_ok=True)
            stream.save(path, default_blueprint=bp)
        elif sink.mode == "connect":
            stream.connect_grpc(sink.url, default_blueprint=bp)
            path = None
        else:
            stream.spawn(default_blueprint=bp)
            path = None
    except Exception as exc:
        warn(who, f"Rerun sink {sink} failed ({exc}); not recording")
        return None
    return Recording(stream, who, path)
