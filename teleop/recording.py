"""Rerun recordings of a run: the one module that speaks Rerun (the control code never imports it).

Every process of a run logs into ONE recording: application id `teleop`, recording id = the run
id. The leader, the follower and the proxy each open their own stream (`python -m leader_site`,
`follower_site`, `netem`), `teleop launch` merges their files, `teleop simulate` logs the whole
run from its trajectory after the run, through the same code (`SiteLog.columns`, one block
of named columns).

Sinks (`--rerun`, the same flag in every program):

| value          | what                                                                      |
|----------------|---------------------------------------------------------------------------|
| `save`         | write OUT/recording.rrd (OUT: the program's output directory)             |
| `connect [URL]`| stream live to a running viewer (default rerun+http://127.0.0.1:9876/proxy); |
|                | if nothing listens there (a 0.2 s TCP probe), save instead, with a warning |
| `spawn`        | start a viewer and stream to it; without a display, save instead          |
| `off`          | nothing                                                                   |

Timelines: `sim_time` (duration, the tick time t_j = j·period, exact in ns) on everything;
`wall_time` (timestamp) where it differs: the wall clock at which a site committed each row (the
end of its tick) and at which the proxy forwarded each message.

Entities. A site's row columns (trajectory.LEADER_COLUMNS / FOLLOWER_COLUMNS) are grouped into a
few Scalars entities, one per plot (GROUPS; the link columns, trajectory.LINK_FIELDS, into
/<site>/link; any other column into /<site>/other, so a new column is recorded without a change
here); SeriesLines names every series ("q_m 1", "u_s ω", ...), `series_of` says which series of
which entity holds a column, and the blueprint's views pick series from these entities.

| path                                   | what                                                     |
|----------------------------------------|----------------------------------------------------------|
| /leader/coordination                   | q_m, then k_g q_m and z_s(t − d1) as the controller used it (used1; else e_m + k_g q_m, (8)) |
| /leader/torques, /leader/errors        | τ_m, τ_K, τ_nn, τ_δ, τ_damp, τ_h; q̇_m, e_m, r_m, ‖Ŵ_m‖   |
| /follower/coordination                 | v_s, z_s, then k_g q_m(t − d2) as the controller used it (used2; else e_s + z_s, (9)) |
| /follower/forces, errors, motion       | u_s and its parts, f_e; e_s, r_s, ż_s, ‖Ŵ_s‖; pose, v_y, μ_c, μ_v |
| /<site>/link                           | d_k, age_k, link_k (code), used_k, due_k                 |
| /<site>/link_state                     | the link monitor's state (StateChange, at each change)   |
| /<site>/events                         | text log: link transitions, the end of the run           |
| /leader/arm/links                      | the 2-DOF arm in 3D (links and joints), 20 Hz            |
| /follower/top/robot, /follower/top/trail | top view: body with a nose (the heading) and the lateral-slip arrow; its trail; 20 Hz (2D views draw y down: y and φ are logged negated) |
| /netem/d1|d2/{imposed,achieved,dropped}| per message: imposed delay, achieved delay (real time only), drops so far |
| /netem/events                          | profile changes                                          |

Per-weight values of Ŵ_m, Ŵ_s are not in the rows (only their norms W_m_norm, W_s_norm), so only
the norms are logged.

Cost: the sites hand over their rows in blocks (the row recorder's FLUSH_ROWS) and a block goes
out as one `send_columns` chunk per entity, one chunk per tick (`SiteLog.step`), so no tick
waits for a whole block: a chunk costs ~0.1-0.2 ms whatever its length. `make bench` prints what
this adds to a site's per-tick CPU time. Nothing here may raise into a control loop: a failure
warns once and turns the recording off. The SDK's batcher writes to the file every 200 ms, so a
killed process's file holds all but its last moments (readable, without footer); close() (in the
sites' `finally`, so also on SIGTERM) writes the footer.
"""

import argparse
import os
import shutil
import socket
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

APP_ID = "teleop"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
MODES = ("save", "connect", "spawn", "off")
FILE_NAME = "recording.rrd"
PROBE_TIMEOUT_S = 0.2       # a viewer on this machine or the LAN answers a TCP connect far sooner
CLOSE_TIMEOUT_S = 2.0       # longest wait for the last data to reach a viewer at the end
VIEW_HZ = 20.0              # the arm drawing, the robot's top view and its trail
SLIP_ARROW_S = 2.0          # the lateral-slip arrow is v_y times this long [s]
NOSE = 0.6                  # the body outline's front point sits this far (× a) ahead: the heading
NETEM_FLUSH = 1000          # proxy messages buffered per direction before they are sent


# ---------------------------------------------------------------------------------------------
# The flag


@dataclass(frozen=True)
class RerunSink:
    """Where a process sends its recording: mode in MODES; url only for connect."""

    mode: str = "off"
    url: str = DEFAULT_URL

    def argv(self) -> list[str]:
        """The flag that asks a child process for this sink."""
        return ["--rerun", self.mode] + ([self.url] if self.mode == "connect" else [])

    def __str__(self) -> str:
        return " ".join(self.argv()[1:])


class _RerunAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):
        mode, rest = values[0], values[1:]
        if mode not in MODES:
            parser.error(f"{option_string}: {mode!r} is not one of {', '.join(MODES)}")
        if mode == "connect":
            if len(rest) > 1:
                parser.error(f"{option_string} connect takes one URL, got {' '.join(rest)}")
            url = rest[0] if rest else DEFAULT_URL
            try:
                _host_port(url)
            except ValueError as exc:
                parser.error(f"{option_string} connect: {exc}")
            setattr(namespace, self.dest, RerunSink("connect", url))
        elif rest:
            parser.error(f"{option_string} {mode} takes no argument, got {' '.join(rest)}")
        else:
            setattr(namespace, self.dest, RerunSink(mode))


def add_rerun_args(p: argparse.ArgumentParser, default: str = "off") -> None:
    """`--rerun save|connect [URL]|spawn|off` (parsed into a RerunSink, attribute `rerun`)."""
    p.add_argument("--rerun", nargs="+", action=_RerunAction, default=RerunSink(default),
                   metavar=("SINK", "URL"),
                   help=f"Rerun recording: save (OUT/{FILE_NAME}), connect [URL] (a running viewer, "
                        f"default {DEFAULT_URL}), spawn (a new viewer) or off; default {default}")


def _host_port(url: str) -> tuple[str, int]:
    parts = urlsplit(url)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https") or not parts.hostname:
        raise ValueError(f"{url!r} is not a viewer URL like {DEFAULT_URL}")
    return parts.hostname, parts.port or (443 if parts.scheme == "rerun+https" else 9876)


def viewer_listening(url: str, timeout_s: float = PROBE_TIMEOUT_S) -> bool:
    """Does anything accept a TCP connection at the viewer URL? (The SDK itself would retry an
    unreachable gRPC target for seconds; this answers in at most timeout_s.)"""
    try:
        with socket.create_connection(_host_port(url), timeout=timeout_s):
            return True
    except OSError:
        return False


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _warn(who: str, text: str) -> None:
    print(f"{who}: warning: {text}", file=sys.stderr, flush=True)


def resolve(sink: RerunSink, who: str, save_to: str | None) -> RerunSink:
    """The sink that will actually work: connect to nothing and spawn without a display become
    save (or off when there is nowhere to save: save_to None), with a warning."""
    instead = f"saving to {save_to} instead" if save_to else "not recording"
    if sink.mode == "connect" and not viewer_listening(sink.url):
        _warn(who, f"no Rerun viewer at {sink.url}; {instead}")
        return RerunSink("save" if save_to else "off")
    if sink.mode == "spawn" and not has_display():
        _warn(who, f"--rerun spawn needs a display (DISPLAY or WAYLAND_DISPLAY); {instead}")
        return RerunSink("save" if save_to else "off")
    if sink.mode == "save" and not save_to:
        raise ValueError("--rerun save needs an output directory")
    return sink


def for_children(sink: RerunSink, who: str = "launch") -> RerunSink:
    """What `teleop launch` asks of its processes: a connect probed once here (save if nothing
    listens), a spawn done once here (one viewer for all three, which they then connect to)."""
    sink = resolve(sink, who, f"each process's {FILE_NAME}")
    if sink.mode != "spawn":
        return sink
    import rerun as rr

    port = 9876
    try:
        rr.RecordingStream(APP_ID).spawn(port=port, connect=False)
    except Exception as exc:  # the viewer binary failed to start
        _warn(who, f"could not start a Rerun viewer ({exc}); saving each process's {FILE_NAME} instead")
        return RerunSink("save")
    return RerunSink("connect", f"rerun+http://127.0.0.1:{port}/proxy")


# ---------------------------------------------------------------------------------------------
# The stream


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
        self._desc = rr.Scalars.descriptor_scalars()

    # Low level: one chunk per call.
    def _times(self, t_ns: np.ndarray, wall_ns: np.ndarray | None) -> list:
        rr = self.rr
        cols = [rr.TimeColumn("sim_time", duration=np.asarray(t_ns, dtype=np.int64).view("timedelta64[ns]"))]
        if wall_ns is not None:
            cols.append(rr.TimeColumn("wall_time", timestamp=np.asarray(wall_ns, dtype=np.int64).view("datetime64[ns]")))
        return cols

    def scalars(self, path: str, times: list, values: np.ndarray) -> None:
        """values (n,) or (n, k): k series of one entity."""
        v = np.ascontiguousarray(values, dtype=np.float64)
        self.send(path, times, [(self._desc, self.pa.array(v.ravel()), _offsets(len(v), v.size // max(len(v), 1)))])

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
            _warn(self.who, f"Rerun recording stopped: {type(exc).__name__}: {exc}")

    def event(self, t_sim: float, wall_ns: int | None, site: str, text: str, level: str = "INFO") -> None:
        """A line in /<site>/events at simulation time t_sim [s] (and wall time, if given)."""
        def send():
            t_ns = np.array([round(t_sim * 1e9)], dtype=np.int64)
            times = self._times(t_ns, None if wall_ns is None else np.array([wall_ns], dtype=np.int64))
            self.columns(f"/{site}/events", times, self.rr.TextLog.columns(text=[text], level=[level]))
        self.guard(send)

    def link_event(self, e: dict) -> None:
        """A link monitor transition (teleop.supervision.event: t, site, from, to, reason; wall_ns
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
                _warn(self.who, f"Rerun flush at exit: {exc}")
            try:
                self.stream.disconnect()
            except Exception as exc:
                _warn(self.who, f"Rerun close: {exc}")


def open_recording(sink: RerunSink, run_id: str, save_dir: Path | None, who: str,
                   blueprint: bool = False) -> Recording | None:
    """The process's stream into the run's recording (None when off). save_dir: where `save`
    (and the fallbacks) write FILE_NAME; blueprint: also send the run's layout (one process does)."""
    path = None if save_dir is None else Path(save_dir) / FILE_NAME
    sink = resolve(sink, who, None if path is None else str(path))
    if sink.mode == "off":
        return None
    import rerun as rr

    stream = rr.RecordingStream(APP_ID, recording_id=run_id, send_properties=blueprint)
    bp = make_blueprint() if blueprint else None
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
        _warn(who, f"Rerun sink {sink} failed ({exc}); not recording")
        return None
    return Recording(stream, who, path)


# ---------------------------------------------------------------------------------------------
# What a site logs


def _series_names(site: str, name: str, width: int) -> list[str]:
    if width == 1:
        return [name]
    if name == "pose":
        return ["x", "y", "φ"]
    if name.startswith("used"):
        base = ("z_s", "ż_s") if site == "leader" else ("q_m", "q̇_m")
        return [f"{name}: {base[0]} 1", f"{name}: {base[0]} 2", f"{name}: {base[1]} 1", f"{name}: {base[1]} 2"]
    if width == 2:
        return [f"{name} {i}" for i in ((1, 2) if site == "leader" else ("v", "ω"))]
    return [f"{name} {i}" for i in range(width)]


# Entities of a site's row columns: one per plot, so a block costs a handful of chunks (a chunk
# costs ~0.1-0.2 ms whatever its length: one entity per column would be two dozen per block).
# The link columns (trajectory.LINK_FIELDS) go to "link"; a column in none of these goes to
# "other", so a new column is recorded without a change here.
GROUPS = {
    "leader": (("coordination", ("q_m",)),
               ("torques", ("tau_m", "tau_K", "tau_nn", "tau_delta", "tau_damp", "tau_h")),
               ("errors", ("e_m", "r_m", "qdot_m", "W_m_norm"))),
    "follower": (("coordination", ("z_s", "v_s")),
                 ("forces", ("u_s", "u_K", "u_nn", "u_delta", "u_damp", "f_e")),
                 ("errors", ("e_s", "r_s", "zdot_s", "W_s_norm")),
                 ("motion", ("pose", "v_y", "mu_c", "mu_v"))),
}
# Series appended to the coordination entity (computed from the row): the paper's comparison.
DERIVED = {"leader": ("k_g q_m 1", "k_g q_m 2", "z_s(t−d1) 1", "z_s(t−d1) 2"),
           "follower": ("k_g q_m(t−d2) v", "k_g q_m(t−d2) ω")}


def column_groups(site: str, columns) -> list[tuple[str, list[tuple[str, int]]]]:
    """[(entity path, [(column, width), ...]), ...] of a site's row columns."""
    from teleop import trajectory

    link = {n for fields in trajectory.LINK_FIELDS.values() for n, _ in fields}
    named = {n: g for g, names in GROUPS[site] for n in names}
    out: dict[str, list] = {g: [] for g, _ in GROUPS[site]}
    for name, width in columns:
        group = "link" if name in link else named.get(name, "other")
        out.setdefault(group, []).append((name, width))
    return [(f"/{site}/{g}", cols) for g, cols in out.items() if cols]


def series_of(site: str, columns) -> dict[str, tuple[str, slice]]:
    """Where each row column is recorded: {column: (entity path, its series in that entity)}."""
    out = {}
    for path, cols in column_groups(site, columns):
        i = 0
        for name, width in cols:
            out[name] = (path, slice(i, i + width))
            i += width
    return out


def series_names(site: str, columns) -> dict[str, list[str]]:
    """{entity path: the names of its series} (SeriesLines)."""
    return {path: [n for name, width in cols for n in _series_names(site, name, width)]
            + (list(DERIVED[site]) if path.endswith("/coordination") else []) for path, cols in column_groups(site, columns)}


@dataclass(frozen=True)
class Geometry:
    """What the drawings need, from the scenario's plant parameters."""

    k_g: float
    L1_m: float      # leader link 1 (θ3 = L1 l2 m2, θ5 = l2 m2 g)
    l2_m: float      # leader link 2 to its centre of mass (θ2 = m2 l2²)
    half_length_m: float  # follower wheel offsets a, b: the body box
    half_width_m: float

    @classmethod
    def of(cls, rs) -> "Geometry":
        from teleop import system

        lp, fp = system.leader(rs).plant, system.follower(rs).plant
        m2l2 = lp.theta5 / fp.g
        return cls(rs.scenario.coupling.k_g, lp.theta3 / m2l2, lp.theta2 / m2l2, fp.a, fp.b)


def arm_points(q: np.ndarray, L1: float, l2: float) -> np.ndarray:
    """(n, 3, 3): base, elbow, link-2 centre of mass of the arm of (36)-(38) for joint angles
    q (n, 2). Joint 1 turns link 1 about the vertical; link 2 swings in the plane across link 1,
    hanging down at q2 = 0 (this is the kinematics whose inertia is (36))."""
    q1, q2 = q[:, 0], q[:, 1]
    c1, s1 = np.cos(q1), np.sin(q1)
    p = np.zeros((len(q), 3, 3))
    p[:, 1, 0], p[:, 1, 1] = L1 * c1, L1 * s1
    p[:, 2, 0] = p[:, 1, 0] - l2 * s1 * np.sin(q2)
    p[:, 2, 1] = p[:, 1, 1] + l2 * c1 * np.sin(q2)
    p[:, 2, 2] = -l2 * np.cos(q2)
    return p


_DONE = object()


def _offsets(n: int, k: int) -> np.ndarray:
    """Row offsets of n rows of k instances each."""
    return np.arange(0, n * k + 1, k, dtype=np.int32)


class _ArrowBatch:
    """A ready Arrow array as a rerun ComponentBatchLike (the protocol: as_arrow_array)."""

    def __init__(self, array):
        self.array = array

    def as_arrow_array(self):
        return self.array


class SiteLog:
    """A site's rows, block by block, into /<site>/... (the networked sites hand over each block
    of rows as they write it; `teleop simulate` hands over its whole trajectory).

    In a control loop a block is not sent at once (two dozen chunks, a few ms, would make one
    tick late every block): `rows` queues it and `step`, called once per tick, sends one chunk."""

    def __init__(self, rec: Recording, site: str, columns, geometry: Geometry, period_ns: int):
        self.rec, self.site, self.column_spec = rec, site, tuple(columns)
        self.geo, self.period_ns = geometry, period_ns
        self.link = next((n for n, _ in self.column_spec if n.startswith("link")), None)
        self.used = next((n for n, _ in self.column_spec if n.startswith("used")), None)
        self.prev_state = None
        self.every = max(1, round(1e9 / (VIEW_HZ * period_ns)))
        self.pending: deque = deque()   # generators, one per queued block: each next() sends one chunk
        self.groups = column_groups(site, self.column_spec)
        self.names = series_names(site, self.column_spec)
        rec.logs.append(self)
        rec.guard(self._statics)

    def _statics(self) -> None:
        rr, s = self.rec.rr, self.site
        for path, names in self.names.items():
            self.rec.static(path, rr.SeriesLines(names=names))
        if s == "leader":
            # negative radii: UI points (the same thickness at any zoom)
            self.rec.static("/leader/arm/base", rr.LineStrips3D([[[0, 0, -0.1], [0, 0, 0]]], colors=[[120, 120, 120]],
                                                                radii=[-2.0]))
            self.rec.static("/leader/arm/links", rr.LineStrips3D.from_fields(radii=[-2.5], colors=[[230, 160, 40]]))
            self.rec.static("/leader/arm/links", rr.Points3D.from_fields(radii=[-5.0], colors=[[240, 240, 240]]))
        else:
            self.rec.static("/follower/top/robot", rr.LineStrips2D.from_fields(colors=[[230, 160, 40]], radii=[-1.5]))
            self.rec.static("/follower/top/robot", rr.Arrows2D.from_fields(colors=[[80, 200, 255]], radii=[-1.5]))
            self.rec.static("/follower/top/trail", rr.Points2D.from_fields(colors=[[150, 150, 150]], radii=[-1.0]))

    def rows(self, first: int, block: np.ndarray, wall_ns: np.ndarray | None = None) -> None:
        """The recorder's sink: block (n, width) of rows first..first+n-1 (copied: the recorder
        reuses its buffer), queued for `step`."""
        from teleop import trajectory

        if self.rec.ok:
            cols = trajectory.split(block.copy(), self.column_spec)
            self.pending.append(self._sends(first, cols, None if wall_ns is None else wall_ns.copy()))

    def step(self) -> None:
        """Send one queued chunk, if any (once per tick)."""
        if self.pending and self.rec.ok:
            self.rec.guard(self._advance)

    def _advance(self) -> None:
        if next(self.pending[0], _DONE) is _DONE:
            self.pending.popleft()

    def drain(self) -> None:
        """Send everything queued."""
        while self.pending and self.rec.ok:
            self.rec.guard(self._advance)

    def columns(self, first: int, cols: dict[str, np.ndarray], wall_ns: np.ndarray | None = None) -> None:
        """Rows first..first+n-1 as named columns (trajectory.split of the rows), sent now."""
        self.pending.append(self._sends(first, cols, wall_ns))
        self.drain()

    def _sends(self, first: int, cols: dict[str, np.ndarray], wall_ns):
        """Send the block's chunks, yielding after each."""
        rec, s = self.rec, self.site
        n = len(next(iter(cols.values())))
        if n == 0:
            return
        j = np.arange(first, first + n, dtype=np.int64)
        times = rec._times(j * self.period_ns, wall_ns)
        k_g = self.geo.k_g
        for path, group in self.groups:
            parts = [cols[name].reshape(n, width) for name, width in group]
            if path.endswith("/coordination"):
                if s == "leader":
                    z = cols[self.used][:, :2] if self.used else cols["e_m"] + k_g * cols["q_m"]   # (8)
                    parts += [k_g * cols["q_m"], z]
                else:
                    parts.append(k_g * cols[self.used][:, :2] if self.used else cols["e_s"] + cols["z_s"])  # (9)
            rec.scalars(path, times, np.concatenate(parts, axis=1))
            yield
        if self.link:
            self._link_state(j, wall_ns, cols[self.link])
            yield
        pick = np.flatnonzero(j % self.every == 0)
        if pick.size:
            sub = rec._times(j[pick] * self.period_ns, None if wall_ns is None else wall_ns[pick])
            if s == "leader":
                self._arm(sub, cols["q_m"][pick])
            else:
                self._top(sub, cols["pose"][pick], cols["v_y"][pick])

    def _link_state(self, j: np.ndarray, wall_ns, code: np.ndarray) -> None:
        """Only the transitions: a StateChange where the code differs from the row before."""
        from teleop.supervision import STATES

        c = np.where(np.isfinite(code) & (code >= 0) & (code < 64), code, -1).astype(np.int64)
        change = np.flatnonzero(np.diff(c, prepend=-2 if self.prev_state is None else self.prev_state))
        self.prev_state = int(c[-1])
        if change.size:
            names = [STATES[k] if 0 <= k < len(STATES) else "" for k in c[change]]
            times = self.rec._times(j[change] * self.period_ns, None if wall_ns is None else wall_ns[change])
            self.rec.columns(f"/{self.site}/link_state", times, self.rec.rr.StateChange.columns(state=names))

    def _arm(self, times, q: np.ndarray) -> None:
        """One chunk: the links as a line strip and the joints as points, one entity."""
        rec, rr, n = self.rec, self.rec.rr, len(q)
        p = arm_points(q, self.geo.L1_m, self.geo.l2_m)
        rec.send("/leader/arm/links", times, [(rr.LineStrips3D.descriptor_strips(), rec.strips(p), _offsets(n, 1)),
                                              (rr.Points3D.descriptor_positions(), rec.points(p.reshape(-1, 3)),
                                               _offsets(n, 3))])

    def _top(self, times, pose: np.ndarray, v_y: np.ndarray) -> None:
        rr = self.rec.rr
        """Two chunks: the robot (its body box with a nose at the front: the heading; the lateral
        slip arrow) and its trail (its own entity: the view shows its whole history)."""
        x, y, phi = pose[:, 0], -pose[:, 1], -pose[:, 2]     # screen y points down: mirror y
        c, s = np.cos(phi), np.sin(phi)
        a, b = self.geo.half_length_m, self.geo.half_width_m
        outline = np.array([[a, b], [-a, b], [-a, -b], [a, -b], [a + NOSE * a, 0.0], [a, b]])
        box = np.empty((len(x), len(outline), 2))
        box[:, :, 0] = x[:, None] + outline[:, 0] * c[:, None] - outline[:, 1] * s[:, None]
        box[:, :, 1] = y[:, None] + outline[:, 0] * s[:, None] + outline[:, 1] * c[:, None]
        rec, one = self.rec, _offsets(len(x), 1)
        centre = rec.points(np.stack([x, y], axis=1))
        # lateral slip along the body's y axis: (−sin φ, cos φ) in the world, (sin φ', −cos φ') on
        # the mirrored screen (φ' = −φ)
        slip = SLIP_ARROW_S * v_y[:, None] * np.stack([s, -c], axis=1)
        rec.send("/follower/top/robot", times, [(rr.LineStrips2D.descriptor_strips(), rec.strips(box), one),
                                                (rr.Arrows2D.descriptor_origins(), centre, one),
                                                (rr.Arrows2D.descriptor_vectors(), rec.points(slip), one)])
        rec.send("/follower/top/trail", times, [(rr.Points2D.descriptor_positions(), centre, one)])


# ---------------------------------------------------------------------------------------------
# What the proxy logs


class NetemLog:
    """Per message of each direction: imposed delay (release − send, simulation time), achieved
    delay (forward − send, wall clock; real time only: in lockstep the release is virtual and
    the message is forwarded at once), drops so far. Buffered, sent every NETEM_FLUSH messages."""

    FIELDS = 4  # send_t_ns, imposed_ns, achieved_ns (or -1), dropped (0/1)

    def __init__(self, rec: Recording, realtime: bool):
        self.rec, self.realtime = rec, realtime
        self.buf = {d: np.empty((NETEM_FLUSH, self.FIELDS), dtype=np.int64) for d in ("d1", "d2")}
        self.wall = {d: np.empty(NETEM_FLUSH, dtype=np.int64) for d in ("d1", "d2")}
        self.n = {"d1": 0, "d2": 0}
        self.dropped = {"d1": 0, "d2": 0}
        self.latest_t_ns = 0     # the newest send time seen: when a profile change takes effect
        rr = rec.rr
        for d in ("d1", "d2"):
            rec.guard(rec.static, f"/netem/{d}/imposed", rr.SeriesLines(names=[f"{d} imposed"]))
            rec.guard(rec.static, f"/netem/{d}/achieved", rr.SeriesLines(names=[f"{d} achieved"]))
            rec.guard(rec.static, f"/netem/{d}/dropped", rr.SeriesLines(names=[f"{d} dropped (count)"]))

    def message(self, direction: str, send_t_ns: int, send_wall_ns: int, release_ns: int,
                forward_wall_ns: int | None, dropped: bool) -> None:
        k = self.n[direction]
        row = self.buf[direction][k]
        self.latest_t_ns = max(self.latest_t_ns, send_t_ns)
        row[0] = send_t_ns
        row[1] = release_ns - send_t_ns
        row[2] = forward_wall_ns - send_wall_ns if (self.realtime and forward_wall_ns and not dropped) else -1
        row[3] = 1 if dropped else 0
        self.wall[direction][k] = forward_wall_ns or send_wall_ns
        self.n[direction] = k + 1
        if k + 1 == NETEM_FLUSH:
            self.flush(direction)

    def flush(self, direction: str | None = None) -> None:
        for d in ([direction] if direction else ["d1", "d2"]):
            if self.n[d]:
                self.rec.guard(self._send, d, self.buf[d][:self.n[d]], self.wall[d][:self.n[d]])
                self.n[d] = 0

    def _send(self, d: str, rows: np.ndarray, wall: np.ndarray) -> None:
        rec = self.rec
        order = np.argsort(rows[:, 0], kind="stable")
        rows, wall = rows[order], wall[order]
        times = rec._times(rows[:, 0], wall)
        rec.scalars(f"/netem/{d}/imposed", times, rows[:, 1] * 1e-9)
        drops = self.dropped[d] + np.cumsum(rows[:, 3])
        self.dropped[d] = int(drops[-1])
        rec.scalars(f"/netem/{d}/dropped", times, drops.astype(np.float64))
        ok = np.flatnonzero(rows[:, 2] >= 0)
        if ok.size:
            rec.scalars(f"/netem/{d}/achieved", rec._times(rows[ok, 0], wall[ok]), rows[ok, 2] * 1e-9)

    def event(self, text: str) -> None:
        """A line in /netem/events, at the newest message's simulation time (safe from any thread)."""
        self.rec.event(self.latest_t_ns * 1e-9, time.time_ns(), "netem", text)

    def close(self) -> None:
        self.flush()
        self.rec.close()


# ---------------------------------------------------------------------------------------------
# A whole run (teleop simulate) and the merge (teleop launch)


def record_run(rec: Recording, rs, traj: dict[str, np.ndarray], events=(), block_rows: int = 10_000) -> None:
    """Log a finished in-process run: both sites' columns (the same SiteLog code as the
    networked sites, in blocks of block_rows) and its link events."""
    from teleop import trajectory

    geo = Geometry.of(rs)
    for site, spec in (("leader", trajectory.LEADER_COLUMNS), ("follower", trajectory.FOLLOWER_COLUMNS)):
        log = SiteLog(rec, site, spec, geo, rs.period_ns)
        n = len(traj["t"])
        for first in range(0, n, block_rows):
            log.columns(first, {name: traj[name][first:first + block_rows] for name, _ in spec})
    for e in events:
        rec.link_event(e)


def record_simulation(sink: RerunSink, rs, traj: dict[str, np.ndarray], events, out_dir: Path) -> None:
    """`teleop simulate --rerun ...`: the finished run into its own recording (run id made here)."""
    run_id = f"simulate-{os.getpid()}-{time.time_ns() % 10**9}"
    rec = open_recording(sink, run_id, out_dir, "simulate", blueprint=True)
    if rec is not None:
        record_run(rec, rs, traj, events)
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
    """Merge the processes' files into one (`rerun rrd merge`: same application and recording id,
    so one recording; blueprint kept). False (warned) if nothing to merge or the merge failed."""
    parts = [p for p in parts if p.exists() and p.stat().st_size > 0]
    exe = rerun_cli()
    if not parts or exe is None:
        return False
    res = subprocess.run([exe, "rrd", "merge", *map(str, parts), "-o", str(out)],
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env={**os.environ, "RERUN_APP_ONLY": "true"})
    if res.returncode != 0:
        tail = res.stderr.strip().splitlines()[-1:] or [""]
        _warn("launch", f"rerun rrd merge failed ({tail[0]}); the per-process recordings are kept")
        out.unlink(missing_ok=True)
        return False
    return True


# ---------------------------------------------------------------------------------------------
# The layout


def _series_owners(site: str, columns) -> dict[str, list[str]]:
    """{entity path: the row column (or "derived") each of its series comes from}."""
    out = {}
    for path, cols in column_groups(site, columns):
        owners = [name for name, width in cols for _ in range(width)]
        out[path] = owners + (["derived"] * len(DERIVED[site]) if path.endswith("/coordination") else [])
    return out


def make_blueprint():
    """The run's layout: a column per site (its drawing, the coordination plot, tabs of the rest)
    and one for the link (monitor states, delays, ages, events)."""
    import rerun as rr
    import rerun.blueprint as rrb

    from teleop import trajectory

    owners = {**_series_owners("leader", trajectory.LEADER_COLUMNS),
              **_series_owners("follower", trajectory.FOLLOWER_COLUMNS)}
    names = {**series_names("leader", trajectory.LEADER_COLUMNS), **series_names("follower", trajectory.FOLLOWER_COLUMNS)}

    def ts(name, *picks):
        """picks: entity paths (all their series) or (path, columns) pairs (only those series)."""
        contents, overrides = [], {}
        for pick in picks:
            path, cols = (pick, None) if isinstance(pick, str) else pick
            contents.append(path)
            if cols is not None and path in owners:
                overrides[path] = rr.SeriesLines(names=names[path], visible_series=[o in cols for o in owners[path]])
        return rrb.TimeSeriesView(name=name, contents=contents, overrides=overrides or None)

    def others(site):
        return [ts(f"{site}: other columns", f"/{site}/other")] if f"/{site}/other" in owners else []

    trail = {"/follower/top/trail": rrb.VisibleTimeRanges(
        timeline="sim_time", range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                 end=rrb.TimeRangeBoundary.cursor_relative()))}
    link_cols = {k: [n for n, _ in f] for k, f in trajectory.LINK_FIELDS.items()}
    leader = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial3DView(name="leader: the arm", origin="/leader/arm",
                              eye_controls=rrb.EyeControls3D(position=[0.45, -0.35, 0.25], look_target=[0.0, 0.0, -0.05],
                                                             eye_up=[0.0, 0.0, 1.0])),
            ts("leader: q_m, k_g q_m against z_s(t − d1)", "/leader/coordination"),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("τ_m and its parts", ("/leader/torques", ["tau_m", "tau_K", "tau_nn", "tau_delta", "tau_damp"])),
            ts("τ_h", ("/leader/torques", ["tau_h"])),
            ts("e_m, r_m", ("/leader/errors", ["e_m", "r_m"])),
            ts("q̇_m", ("/leader/errors", ["qdot_m"])),
            ts("‖Ŵ_m‖", ("/leader/errors", ["W_m_norm"])),
            *others("leader"),
            active_tab=0),
        name="leader")
    follower = rrb.Vertical(
        rrb.Horizontal(
            rrb.Spatial2DView(name="follower: top view (trail, body, slip)", origin="/follower/top", overrides=trail),
            ts("follower: v_s, z_s against k_g q_m(t − d2)", "/follower/coordination"),
            column_shares=[1, 1.4]),
        rrb.Tabs(
            ts("u_s and its parts", ("/follower/forces", ["u_s", "u_K", "u_nn", "u_delta", "u_damp"])),
            ts("e_s, r_s", ("/follower/errors", ["e_s", "r_s"])),
            ts("ż_s, v_y", ("/follower/errors", ["zdot_s"]), ("/follower/motion", ["v_y"])),
            ts("f_e", ("/follower/forces", ["f_e"])),
            ts("μ_c, μ_v", ("/follower/motion", ["mu_c", "mu_v"])),
            ts("‖Ŵ_s‖", ("/follower/errors", ["W_s_norm"])),
            *others("follower"),
            active_tab=0),
        name="follower")
    link = rrb.Vertical(
        rrb.StateTimelineView(name="link monitor", contents=["/leader/link_state", "/follower/link_state"]),
        ts("delay: imposed (sites, proxy), achieved (proxy)", ("/leader/link", link_cols[1][:1]),
           ("/follower/link", link_cols[2][:1]), "/netem/d1/imposed", "/netem/d2/imposed", "/netem/d1/achieved",
           "/netem/d2/achieved"),
        ts("age of the sample held", ("/leader/link", link_cols[1][1:2]), ("/follower/link", link_cols[2][1:2])),
        rrb.TextLogView(name="events", contents=["/leader/events", "/follower/events", "/netem/events"]),
        row_shares=[1, 2, 2, 2],
        name="link")
    return rrb.Blueprint(rrb.Horizontal(leader, follower, link, column_shares=[2, 2, 1.4]),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         rrb.TimePanel(state="collapsed", timeline="sim_time", play_state="following"))


# ---------------------------------------------------------------------------------------------
# Reading back


def read_scalars(path: Path) -> tuple[list[str], dict[str, tuple[np.ndarray, np.ndarray]]]:
    """(recording ids, {entity: (sim_time [ns] (n,), values (n, k))}) of every Scalars entity in
    an .rrd, sorted by sim_time. Works on a file without footer (a killed process's) too."""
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
        if "Scalars:scalars" not in names or "sim_time" not in names:
            continue
        t = batch.column("sim_time").cast("int64").to_numpy()
        v = batch.column("Scalars:scalars").flatten().to_numpy(zero_copy_only=False).reshape(len(t), -1)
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
