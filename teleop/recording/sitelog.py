"""What a site logs: its rows, block by block, as one entity of series (entities.path), the link
monitor's state changes, two drawings at VIEW_HZ (the arm in 3D, the robot's top view and its
trail) and, on a leader with a live source, its operator stream (entities.operator_path)."""

from collections import deque
from dataclasses import dataclass

import numpy as np

from leader_site.kinematics import arm_points, link_lengths
from teleop.config import system
from teleop.config.task import TaskConfig
from teleop.link.supervision import STATES
from teleop.recording import entities
from teleop.recording.stream import Recording, offsets
from teleop.results import trajectory

VIEW_HZ = 20.0              # the arm drawing, the robot's top view and its trail
SLIP_ARROW_S = 2.0          # the lateral-slip arrow is v_y times this long [s]
NOSE = 0.6                  # the body outline's front point sits this far (× a) ahead: the heading
# Rows a chunk of a saved recording holds at least: the file keeps an index entry per chunk for
# its footer (~2 KB of a site's memory per block at 1 kHz), so a decimated record level sends
# its rows in chunks of this many instead of one a block, and the memory stays flat over an hour.
SAVED_CHUNK_ROWS = 1000


@dataclass(frozen=True)
class Geometry:
    """What the drawings need, from the scenario's plant parameters and its [task]."""

    k_g: float
    L1_m: float      # leader link 1 (θ3 = L1 l2 m2, θ5 = l2 m2 g)
    l2_m: float      # leader link 2 to its centre of mass (θ2 = m2 l2²)
    half_length_m: float  # follower wheel offsets a, b: the body box
    half_width_m: float
    task: TaskConfig | None = None   # the course and obstacles (None: no task)

    @classmethod
    def of(cls, rs) -> "Geometry":
        lp, fp = system.leader(rs).plant, system.follower(rs).plant
        L1, l2 = link_lengths(lp.theta2, lp.theta3, lp.theta5, fp.g)
        task = rs.scenario.task
        return cls(rs.scenario.coupling.k_g, L1, l2, fp.a, fp.b, task if task.active else None)


def _screen(xy) -> np.ndarray:
    """World (x, y) [m] → the 2D view's (x, −y): screen y points down."""
    out = np.array(xy, dtype=np.float64).reshape(-1, 2).copy()
    out[:, 1] *= -1.0
    return out


def _circle(x: float, y: float, r: float, n: int = 48) -> np.ndarray:
    a = np.linspace(0.0, 2.0 * np.pi, n + 1)
    return _screen(np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1))


_DONE = object()


class SiteLog:
    """A site's rows, block by block, into /<site>/... (the networked sites hand over each block
    of rows as they write it; `teleop simulate` hands over its whole trajectory).

    In a control loop a block is not sent at once (its chunks, a few ms, would make one tick late
    every block): `rows` queues it and `step`, called once per tick, sends one chunk. A link-state
    change (`event`) is queued likewise: a chunk of one line costs a tick ~0.4 ms on a loaded host.
    Rerun's and Arrow's builders are warmed up before the loop: their first use cost ~20 ms.
    Saved to a file, the rows of decimated blocks are held until they make SAVED_CHUNK_ROWS (a
    live viewer gets every block as it comes)."""

    def __init__(self, rec: Recording, site: str, columns, geometry: Geometry, period_ns: int, stride: int = 1):
        self.rec, self.site, self.column_spec, self.stride = rec, site, tuple(columns), stride
        self.geo, self.period_ns = geometry, period_ns
        self.link = next((n for n, _ in self.column_spec if n.startswith("link")), None)
        self.used = next((n for n, _ in self.column_spec if n.startswith("used")), None)
        self.prev_state = None
        self.touching, self.peak = False, 0.0   # the follower's contact at the last row sent, its peak F_n
        self.every = max(1, round(1e9 / (VIEW_HZ * period_ns)))
        self.pending: deque = deque()   # generators, one per queued block: each next() sends one chunk
        self.held: list = []            # (first, cols, wall) of the decimated rows not yet queued
        self.held_rows = 0
        self.chunk_rows = SAVED_CHUNK_ROWS if rec.path is not None else 1
        self.path = entities.path(site)
        self.fields = [s.field for s in entities.series(site, self.column_spec)]
        rec.logs.append(self)
        rec.guard(self._statics)
        rec.guard(rec.warm_up)

    def _statics(self) -> None:
        rr, s = self.rec.rr, self.site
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
            if self.geo.task is not None:
                self._course(self.geo.task)

    def _course(self, t: TaskConfig) -> None:
        """The course, static: its centre line (thin), gates (green, numbered from 1), the goal (a
        blue ring), circles (filled discs) and walls (their thickness); radii in metres."""
        rr, static = self.rec.rr, self.rec.static
        line_p, gates_p, goal_p, circles_p, walls_p = entities.COURSE_PATHS
        static(entities.CONTACTS_PATH, rr.Points2D.from_fields(colors=[[230, 40, 40]], radii=[-4.0]))
        if t.has_course:
            static(line_p, rr.LineStrips2D([_screen(t.centre_line())], colors=[[120, 120, 120]], radii=[-0.5]))
            static(goal_p, rr.LineStrips2D([_circle(*t.goal)], colors=[[60, 120, 230]], radii=[-2.0], labels=["goal"]))
        if t.gates:
            static(gates_p, rr.LineStrips2D([_screen([g[:2], g[2:]]) for g in t.gates], colors=[[40, 170, 60]],
                                            radii=[-2.5], labels=[f"gate {i + 1}" for i in range(len(t.gates))]))
        elif t.waypoints:
            static(gates_p, rr.LineStrips2D([_circle(*w) for w in t.waypoints], colors=[[40, 170, 60]], radii=[-2.0],
                                            labels=[f"waypoint {i + 1}" for i in range(len(t.waypoints))]))
        if t.circles:
            static(circles_p, rr.Points2D(_screen([c[:2] for c in t.circles]), radii=[c[2] for c in t.circles],
                                          colors=[[90, 90, 90]]))
        if t.walls:
            static(walls_p, rr.LineStrips2D([_screen([w[:2], w[2:4]]) for w in t.walls],
                                            radii=[w[4] / 2 for w in t.walls], colors=[[90, 90, 90]]))

    def event(self, e: dict) -> None:
        """A link-state change (Recording.link_event), queued for `step`."""
        if self.rec.ok:
            self.pending.append(self._sends_event(e))

    def _sends_event(self, e: dict):
        """One chunk, sent at the first next() (a generator, as the blocks' are)."""
        self.rec.link_event(e)
        return
        yield

    def rows(self, first: int, block: np.ndarray, wall_ns: np.ndarray | None = None) -> None:
        """The recorder's sink: block (n, width) of rows first..first+n-1 (copied: the recorder
        reuses its buffer), queued for `step`; of them, only the rows j with j % stride == 0 (the
        record level's, teleop/results/record.py)."""
        if self.rec.ok:
            skip = (-first) % self.stride
            cols = trajectory.split(block[skip::self.stride].copy(), self.column_spec)
            wall = None if wall_ns is None else wall_ns[skip::self.stride].copy()
            self.held.append((first + skip, cols, wall))
            self.held_rows += len(block[skip::self.stride])
            if self.held_rows >= self.chunk_rows:
                self._queue_held()

    def _queue_held(self) -> None:
        """The held rows (contiguous at the stride) as one queued block."""
        if not self.held:
            return
        first, held = self.held[0][0], self.held
        cols = held[0][1] if len(held) == 1 else {k: np.concatenate([h[1][k] for h in held]) for k in held[0][1]}
        wall = None if held[0][2] is None else np.concatenate([h[2] for h in held])
        self.held, self.held_rows = [], 0
        self.pending.append(self._sends(first, cols, wall, self.stride))

    def step(self) -> None:
        """Send one queued chunk, if any (once per tick)."""
        if self.pending and self.rec.ok:
            self.rec.guard(self._advance)

    def _advance(self) -> None:
        if next(self.pending[0], _DONE) is _DONE:
            self.pending.popleft()

    def drain(self) -> None:
        """Send everything queued and held."""
        self._queue_held()
        while self.pending and self.rec.ok:
            self.rec.guard(self._advance)

    def operator(self, block: dict[str, list], first: int) -> None:
        """The operator stream's ticks first..first+n-1 (teleop/operator/stream.py's StreamWriter:
        a block's columns, one entry per tick, never changed after), queued for `step`."""
        if self.rec.ok:
            self.pending.append(self._sends_operator(block, first))

    def _sends_operator(self, rows: dict[str, list], start: int):
        """Of the block's ticks start.., those the record level keeps (j % stride == 0): the struct
        built in one tick, sent in the next."""
        stop = start + len(rows["t_s"])
        first = start + (-start) % self.stride
        pick = slice(first - start, stop - start, self.stride)
        n = len(range(first, stop, self.stride))
        if n == 0:
            return
        values = np.full((n, len(entities.OPERATOR_SERIES)), np.nan)
        values[:, 0] = rows["input_t_s"][pick]
        for k, axes in enumerate(rows["axes"][pick]):
            values[k, 1:1 + min(4, len(axes))] = axes[:4]
        values[:, 5] = [sum(1 << i for i, b in enumerate(bs) if b) for bs in rows["buttons"][pick]]
        for col, name in ((6, "enable"), (7, "engaged"), (8, "q_d1"), (9, "q_d2"), (10, "latency_ms")):
            values[:, col] = rows[name][pick]
        struct = self.rec.struct(values, [s.field for s in entities.operator_series()])
        times = self.rec._times(np.arange(first, stop, self.stride, dtype=np.int64) * self.period_ns, None)
        yield
        self.rec.send_series(entities.operator_path(), times, struct)

    def columns(self, first: int, cols: dict[str, np.ndarray], wall_ns: np.ndarray | None = None) -> None:
        """Rows first..first+n-1 as named columns (trajectory.split of the rows), sent now."""
        self.pending.append(self._sends(first, cols, wall_ns))
        self.drain()

    def _sends(self, first: int, cols: dict[str, np.ndarray], wall_ns, stride: int = 1):
        """Send the block's chunks (rows first, first + stride, ...), yielding after each."""
        rec, s = self.rec, self.site
        n = len(next(iter(cols.values())))
        if n == 0:
            return
        j = first + stride * np.arange(n, dtype=np.int64)
        times = rec._times(j * self.period_ns, wall_ns)
        k_g = self.geo.k_g
        parts = [cols[name].reshape(n, width) for name, width in self.column_spec]
        if s == "leader":   # entities.DERIVED
            parts.append(k_g * cols["q_m"])
        else:
            parts.append(k_g * cols[self.used][:, :2] if self.used else cols["e_s"] + cols["z_s"])  # (9)
        rows = rec.struct(np.concatenate(parts, axis=1), self.fields)
        yield       # building the rows' struct costs a tick about what sending it does: a tick each
        rec.send_series(self.path, times, rows)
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
                touching = pick[cols["f_n"][pick] > 0.0]
                if touching.size and self.geo.task is not None:
                    self._contacts(j[touching], wall_ns if wall_ns is None else wall_ns[touching],
                                   cols["pose"][touching], cols["n_c"][touching])
        if s == "follower":
            yield from self._contact_events(j, wall_ns, cols["f_n"])

    def _contacts(self, j: np.ndarray, wall_ns, pose: np.ndarray, n_c: np.ndarray) -> None:
        """One chunk: the point where the robot's disc touches, p + R n_c, at each drawn row in contact."""
        times = self.rec._times(j * self.period_ns, wall_ns)
        at = _screen(pose[:, :2] + self.geo.task.robot_radius_m * n_c)
        self.rec.send(entities.CONTACTS_PATH, times, [(self.rec.rr.Points2D.descriptor_positions(),
                                                       self.rec.points(at), offsets(len(j), 1))])

    def _contact_events(self, j: np.ndarray, wall_ns, f_n: np.ndarray):
        """A line in /follower/events where a contact begins (F_n rises above 0) and where it ends,
        with its peak force; a generator, yielding after each line (a chunk each)."""
        touching = f_n > 0.0
        start = 0   # where the open contact's rows begin in this block
        for i in np.flatnonzero(touching != np.concatenate([[self.touching], touching[:-1]])):
            wall = None if wall_ns is None else int(wall_ns[i])
            if touching[i]:
                self.peak = 0.0
                self.rec.event(j[i] * self.period_ns * 1e-9, wall, "follower", "contact begins", "WARN")
            else:
                self.peak = max(self.peak, float(np.max(f_n[start:i])))
                self.rec.event(j[i] * self.period_ns * 1e-9, wall, "follower",
                               f"contact ends (peak F_n {self.peak:.1f} N)")
            start = i
            yield
        if touching[-1]:
            self.peak = max(self.peak, float(np.max(f_n[start:])))
        self.touching = bool(touching[-1])

    def _link_state(self, j: np.ndarray, wall_ns, code: np.ndarray) -> None:
        """Only the transitions: a StateChange where the code differs from the row before."""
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
        rec.send("/leader/arm/links", times, [(rr.LineStrips3D.descriptor_strips(), rec.strips(p), offsets(n, 1)),
                                              (rr.Points3D.descriptor_positions(), rec.points(p.reshape(-1, 3)),
                                               offsets(n, 3))])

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
        rec, one = self.rec, offsets(len(x), 1)
        centre = rec.points(np.stack([x, y], axis=1))
        # lateral slip along the body's y axis: (−sin φ, cos φ) in the world, (sin φ', −cos φ') on
        # the mirrored screen (φ' = −φ)
        slip = SLIP_ARROW_S * v_y[:, None] * np.stack([s, -c], axis=1)
        rec.send("/follower/top/robot", times, [(rr.LineStrips2D.descriptor_strips(), rec.strips(box), one),
                                                (rr.Arrows2D.descriptor_origins(), centre, one),
                                                (rr.Arrows2D.descriptor_vectors(), rec.points(slip), one)])
        rec.send("/follower/top/trail", times, [(rr.Points2D.descriptor_positions(), centre, one)])
