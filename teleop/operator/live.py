"""A live source at the leader's ticks: each tick its newest sample goes through the safety rules
and the mapping into the q_d row the leader's tick reads (leader_site/site.py), and the tick is
added to the run's operator stream (teleop/operator/stream.py).

The source reads its device or page on a thread of its own and hands over only its newest sample
(`LiveSource.poll`, one reference swapped under the GIL: no lock on the tick's path). The tick
costs a poll, the safety step, the mapping, the arm's torque for the record, a dozen appends and
the status it shows the source (one dict): microseconds against the 1 ms period.

The status (`LiveSource.show`, each tick):

| key      | what                                                                          |
|----------|-------------------------------------------------------------------------------|
| t_s      | the tick's time [s]                                                           |
| link     | the leader's link state (ok, bridging, safe_stop, recovering)                 |
| engaged, reason | whether the hands drive, and why (teleop/operator/safety.py)           |
| q_d, tau_h | the intended position [rad] and the arm's torque [N m]                      |
| v, pose  | the follower as delivered to the leader: z_s (v [m/s], ω [rad/s]), and that velocity integrated into a pose [m, m, rad] from the origin |
| d1       | the follower → leader delay now [s]: the newest sample's achieved delay, its sending to its arrival (NaN before one) |
| latency_ms | the input latency of the newest input a tick took [ms] (NaN before one)     |
| terrain  | "before" or "after" [follower] t_terrain_s                                    |
| follower | the follower's own report (`report`): its true pose, its velocity, d2 and its link state, or None before one |
| course   | the course's contact and timer at that pose (teleop/site/course.py), or None without [task] |
"""

import math
import time
from pathlib import Path
from typing import Callable

import numpy as np

from teleop.operator import sources, stream
from teleop.operator.hand import hand_torque
from teleop.operator.safety import Safety, command
from teleop.operator.console import Serving
from teleop.operator.sources import LiveSource


class LiveOperator:
    def __init__(self, source: LiveSource, sc, rows: np.ndarray, out: Path, course=None):
        """sc: the run's Scenario (its [operator] mapping, arm and timeout); rows: the leader's
        (1, 4) q_d row, rewritten in place each tick; out: the stream file; course: what the
        status says of the course at the seen pose (teleop/site/course.py CourseView), or None."""
        if rows.shape != (1, 4):
            raise ValueError(f"a live source drives one q_d row, got rows of shape {rows.shape}")
        self.source, self.rows = source, rows
        self.mapping, self.hand = sc.operator_mapping(), sc.hand()
        self.safety = Safety(sc.operator.timeout_s)
        self.writer = stream.StreamWriter(out)
        self.clock: Callable[[], float] | None = None
        self.period_s = 1.0 / sc.run.exchange_hz
        self.t_terrain_s = sc.follower.t_terrain_s
        self.pose = [0.0, 0.0, 0.0]   # the follower's pose as the leader sees it: its delivered velocity integrated
        self.course = course   # the course's contact and timer at that pose
        self.latency_ms = math.nan
        self.follower: dict | None = None

    def start(self, clock: Callable[[], float]) -> None:
        """clock(): the leader's time [s] now, the time of the tick it is in."""
        self.clock = clock
        self.source.start(clock)

    def tick(self, t_s: float, link_stopped: bool, link_state: str, x: np.ndarray, remote: np.ndarray,
             d1_s: float = math.nan) -> None:
        """Before the leader's tick at t_s: its q_d from the newest input; x: the device's state
        [q_m, q̇_m] at t_s; remote: what the leader's law used of the follower at the last tick
        (teleop/kernels/body.py: [z_s, ...], z_s the follower's velocity (v, ω) as delivered);
        d1_s: the follower → leader delay now [s] (NaN: none yet)."""
        sample = self.source.poll()
        latency_ms = math.nan
        if sample is not None:
            latency_ms = time.time() * 1e3 - sample.wall_ms
            self.latency_ms = latency_ms
            self.safety.offer(sample)
        hands = self.safety.step(self.clock(), link_stopped)
        q_d = command(hands, self.mapping)
        self.rows[0, 2], self.rows[0, 3] = q_d
        # The torque as written (py_func): a compiled call from Python costs more than the rest of
        # the tick, and the same IEEE operations give the leader tick's own value.
        tau_h = hand_torque.py_func(self.hand, q_d, (float(x[0]), float(x[1])), (float(x[2]), float(x[3])))[0]
        self.writer.add(t_s, hands, q_d, tau_h, latency_ms)
        v, w = float(remote[0]), float(remote[1])
        if v == v and w == w:   # not NaN (nothing delivered yet reads zero)
            px, py, phi = self.pose
            self.pose = [px + v * math.cos(phi) * self.period_s, py + v * math.sin(phi) * self.period_s,
                         phi + w * self.period_s]
        course = None if self.course is None else self.course.step(t_s, self.pose)
        self.source.show({"t_s": t_s, "link": link_state, "engaged": hands.engaged, "reason": hands.reason,
                          "q_d": q_d, "tau_h": tau_h, "v": (v, w), "pose": tuple(self.pose), "d1": d1_s,
                          "latency_ms": self.latency_ms,
                          "terrain": "before" if t_s < self.t_terrain_s else "after", "follower": self.follower,
                          "course": course})

    def report(self, obj: dict) -> None:
        """A report of the follower's, from its status key (teleop/site/loop.py: kind "truth"),
        shown with the next status."""
        self.follower = obj

    def close(self) -> None:
        try:
            self.source.close()
        finally:
            self.writer.close()


def open_for(sc, rows: np.ndarray, out_dir: Path, serving: Serving = Serving(), course=None) -> LiveOperator | None:
    """The run's live operator, writing out_dir/operator.parquet; None when the source is the
    script or a replay (nothing to read while the run goes). serving: where a source that serves a
    page listens (SourceKind.serves); course: as LiveOperator's."""
    kind, arg = sources.kind_of(sc.operator.source, f"{sc.source}: [operator] source")
    if not kind.live:
        return None
    source = kind.open(arg, sc, Path(out_dir), serving) if kind.serves else kind.open(arg, sc, Path(out_dir))
    return LiveOperator(source, sc, rows, Path(out_dir) / stream.FILE_NAME, course)
