"""What the proxy logs: per message of each direction, the imposed delay, the drops so far and, in
real time, the achieved delay (NaN for a message not forwarded), one entity per direction
(entities.netem_path: a second entity for the achieved delay cost every message a row id and
two timestamps more, 1.9 MB per direction in a 100 s real-time run), buffered and sent every
NETEM_FLUSH messages, on the `sim_time` timeline only: the wall clocks of a message are the
proxy's log's (netem/messagelog.py, `messages.parquet`), and a `wall_time` timeline beside them
here was a second copy, 1.2 MB of a 100 s real-time run."""

import time

import numpy as np

from teleop.recording import entities
from teleop.recording.stream import Recording

NETEM_FLUSH = 1000          # proxy messages buffered per direction before they are sent


class NetemLog:
    """Per message of each direction: imposed delay (release − send, simulation time), achieved
    delay (forward − send, wall clock; real time only: in lockstep the release is virtual and
    the message is forwarded at once), drops so far. Buffered, sent every NETEM_FLUSH messages."""

    FIELDS = 4  # send_t_ns, imposed_ns, achieved_ns (or -1), dropped (0/1)

    def __init__(self, rec: Recording, realtime: bool):
        self.rec, self.realtime = rec, realtime
        self.buf = {d: np.empty((NETEM_FLUSH, self.FIELDS), dtype=np.int64) for d in ("d1", "d2")}
        self.n = {"d1": 0, "d2": 0}
        self.dropped = {"d1": 0, "d2": 0}
        self.latest_t_ns = 0     # the newest send time seen: when a profile change takes effect

    def message(self, direction: str, send_t_ns: int, send_wall_ns: int, release_ns: int,
                forward_wall_ns: int | None, dropped: bool) -> None:
        k = self.n[direction]
        row = self.buf[direction][k]
        self.latest_t_ns = max(self.latest_t_ns, send_t_ns)
        row[0] = send_t_ns
        row[1] = release_ns - send_t_ns
        row[2] = forward_wall_ns - send_wall_ns if (self.realtime and forward_wall_ns and not dropped) else -1
        row[3] = 1 if dropped else 0
        self.n[direction] = k + 1
        if k + 1 == NETEM_FLUSH:
            self.flush(direction)

    def flush(self, direction: str | None = None) -> None:
        for d in ([direction] if direction else ["d1", "d2"]):
            if self.n[d]:
                self.rec.guard(self._send, d, self.buf[d][:self.n[d]])
                self.n[d] = 0

    def _send(self, d: str, rows: np.ndarray) -> None:
        rec = self.rec
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        times = rec._times(rows[:, 0], None)
        drops = self.dropped[d] + np.cumsum(rows[:, 3])
        self.dropped[d] = int(drops[-1])
        columns = [rows[:, 1] * 1e-9, drops]
        if self.realtime:
            columns.append(np.where(rows[:, 2] >= 0, rows[:, 2] * 1e-9, np.nan))
        rec.series(entities.netem_path(d), times, np.column_stack(columns), entities.netem_series(self.realtime))

    def event(self, text: str) -> None:
        """A line in /netem/events, at the newest message's simulation time (safe from any thread)."""
        self.rec.event(self.latest_t_ns * 1e-9, time.time_ns(), "netem", text)

    def close(self) -> None:
        self.flush()
        self.rec.close()
