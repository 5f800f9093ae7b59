"""A site as a networked process: the same site step as the in-process runner, fed by Zenoh.

Per exchange tick j, as in teleop/runners/inprocess.py:
1. send the site's state at t_j (seq = j) on its raw key (the proxy delays it); in lockstep it is
   held in a batch that goes out when the site must wait for its peer (teleop/net/wire.py);
2. take the latest remote sample due by t_j:
   - lockstep (virtual time): the proxy stamps each message with its release time and forwards
     it at once (drop notices included); the site waits until it holds the remote's message of
     tick j (every later one is released after t_j, since d ≥ 0), then releases those due;
   - realtime: ticks are paced by absolute wall-clock deadlines from a common start; the proxy
     holds each message until its release, and the site takes whatever has arrived;
3. integrate its plant and controller to t_{j+1} (leader_tick or follower_tick).
Records stream to disk (rows.f64, arrivals.i64, timing.f64) in blocks of FLUSH_ROWS, and every
queue is bounded or bounded by the delays (never by the run's length), so memory stays flat
however long the run; meta.json closes the run, with what the bounded queues refused.
"""

import argparse
import heapq
import json
import sys
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from follower_site import site as fsite
from leader_site import site as lsite
from teleop import recording
from teleop.config import scenario, system
from teleop.errors import USER_ERRORS, RunFailure, describe, report_bug, started
from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH
from teleop.link import exchange
from teleop.link import supervision as sv
from teleop.net import pacing, process, security, transport, wire
from teleop.net.clock import RunClock
from teleop.net.keys import Keys
from teleop.operator import live
from teleop.net.security import CLOCK_SKEW_NS, RATE_PER_PERIOD, STATUS_RATE_HZ
from teleop.recording import RerunSink, add_rerun_args
from teleop.results import record, trajectory

CLOCKS = ("realtime", "lockstep")
START_LEAD_NS = 300_000_000   # realtime: the common start is announced this far ahead
WAIT_REMOTE_S = 10.0          # lockstep: longest wait for a remote tick before giving up
CONNECT_TIMEOUT_MS = 10_000   # how long a site retries its first connection to the router
SEEN_WINDOW = 1 << 14         # sequence numbers a site remembers, at least (_Receiver.seen: 128 KB)
FLUSH_ROWS = 1000
GONE_AFTER_NS = 10_000_000    # realtime: a peer missing this long (not having said done) is gone
INBOX_LEN = security.INBOUND_BURST   # inbound samples queued at most (> the longest lookahead: 1150 ticks at s6)


class SiteFailure(RunFailure):
    """The run cannot go on (the other site or the proxy is gone, a queue overflowed); the message
    says which (the site's name is not in it: site_main and meta.json's outcome name the site)."""


@dataclass(frozen=True)
class SiteConfig:
    site: str                      # leader | follower
    scenario: Path
    overrides: tuple[str, ...]
    case: str | None
    setting: str | None
    seed: int | None
    duration_s: float | None
    run_id: str
    connect: tuple[str, ...]
    listen: tuple[str, ...]
    clock: str
    direct: bool
    out: Path
    secure: Path | None = None     # certificate directory: TLS, own certificate, access rules (teleop certs)
    rerun: RerunSink = RerunSink()  # where the Rerun recording goes (teleop/recording/sink.py)
    rt_priority: int | None = None  # SCHED_FIFO priority (teleop/net/pacing.py); None: the normal scheduler
    record: str = "full"           # the record level (teleop/results/record.py): what the recording holds


class _Site:
    """What differs between the two sites: their plant, controller, message body and exchange
    function (teleop/link/exchange.py, with the run's scheme compiled in). The rest of a tick
    (receive, supervise, record) is common and below."""

    name: str
    other: str
    inbound: str
    hands = None   # the leader's live operator (teleop/operator/live.py), read before each tick

    def __init__(self, rs, setup, state, exchange_fn, static):
        self.rs, self.setup, self.state, self.c = rs, setup, state, setup.c0.copy()
        self.supervision = system.supervision(rs, self.name)
        self.sup, self.kf = sv.new_state(self.supervision)
        self.chan = np.zeros(exchange.CHAN_WIDTH)
        self.columns = trajectory.columns(rs.scheme, self.name)
        self.width = trajectory.width(rs.scheme, self.name)
        self._exchange = exchange_fn
        self._static = (*static, self.supervision)   # the exchange arguments fixed over a run

    def step(self, arrived, n_arrived, held, t0, h, n_sub, alive, prof, age, due, used, ev, row, out):
        """One exchange tick after the receive: teleop.link.exchange, one compiled call."""
        return self._exchange(arrived, n_arrived, held, self.state, self.c, *self._static, self.sup, self.kf,
                              self.chan, t0, h, n_sub, alive, prof[0], prof[1], prof[2], prof[3], age, due, used, ev, row, out)


class _Leader(_Site):
    name, other, inbound = "leader", "follower", "d1"

    def __init__(self, rs):
        S = system.leader(rs)
        super().__init__(rs, S, S.x0.copy(), exchange.exchanges(rs.scheme)[0],
                         (S.plant, S.site, S.control, S.operator_rows))

    def outgoing(self, out):
        lsite.outgoing(self.state, self.setup.site, out)

    def initial_remote(self, out):
        other = system.follower(self.rs)
        fsite.outgoing(other.s0, other.site, out)


class _Follower(_Site):
    name, other, inbound = "follower", "leader", "d2"

    def __init__(self, rs):
        S = system.follower(rs)
        super().__init__(rs, S, S.s0.copy(), exchange.exchanges(rs.scheme)[1],
                         (S.plant, S.site, S.control, S.f_e_windows))

    def outgoing(self, out):
        fsite.outgoing(self.state, self.setup.site, out)

    def initial_remote(self, out):
        other = system.leader(self.rs)
        lsite.outgoing(other.x0, other.site, out)


@dataclass
class _Counters:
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


class _Recorder:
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


def _inbound_key(cfg: SiteConfig, keys: Keys, other: str) -> str:
    return keys.raw(other) if cfg.direct else keys.delivered(cfg.site)


class _Outputs:
    """What a site writes while it runs (DIR/rows.f64, arrivals.i64, timing.f64, events.jsonl and
    the Rerun recording) and, on close, DIR/meta.json."""

    def __init__(self, cfg: SiteConfig, rs, site: _Site):
        cfg.out.mkdir(parents=True, exist_ok=True)
        self.rec = (recording.open_recording(cfg.rerun, cfg.run_id, cfg.out, cfg.site,
                                             blueprint=rs.scheme if cfg.site == "leader" else None)
                    if cfg.record != "summary" else None)
        self.sitelog = sitelog = (recording.SiteLog(self.rec, cfg.site, site.columns, recording.Geometry.of(rs),
                                                    rs.period_ns, record.stride(cfg.record, rs.period_ns))
                                  if self.rec else None)
        # A row is the exchange's, as in-process (trajectory.records: one compiled exchange for both)
        self.rows = _Recorder(cfg.out / "rows.f64", trajectory.records(FLUSH_ROWS, site.width),
                              sink=sitelog and sitelog.rows, step=sitelog and sitelog.step)
        # seq, send wall, receive wall, imposed delay [ns]
        self.arrivals = _Recorder(cfg.out / "arrivals.i64", np.empty((FLUSH_ROWS, 4), np.int64))
        self.timing = _Recorder(cfg.out / "timing.f64", np.empty((FLUSH_ROWS, 1)))   # real time: each tick's lateness [ns]
        self.events = _Events(cfg.out / "events.jsonl", cfg.site)
        self.events.rerun = sitelog

    def close(self, cfg: SiteConfig, rs, site: _Site, outcome: str, counters: _Counters, rejects, meta: dict) -> None:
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
                         "setting": rs.setting, "seed": rs.seed, "duration_s": rs.duration_s, "direct": cfg.direct}}
        (cfg.out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")


@dataclass
class _Ports:
    """The site's endpoints on its link: what it receives, publishes and watches."""

    inbox: transport.Inbox
    peer_status: transport.Inbox
    presence: transport.Presence
    outlet: transport.Outlet
    status: transport.Outlet
    needed: set
    proxy_status: transport.Inbox | None   # the proxy's epochs and acknowledgements (None: direct, no proxy)


def _session_config(cfg: SiteConfig, keys: Keys):
    router = cfg.direct and cfg.site == "leader"
    tls = security.secured(cfg.secure, cfg.site)
    return transport.make_config("router" if router else "client", () if router else cfg.connect,
                                 cfg.listen if router else (), connect_timeout_ms=CONNECT_TIMEOUT_MS, tls=tls,
                                 access=security.access_control(keys, hub="leader") if tls and router else None)


def _join(cfg: SiteConfig, link: transport.Link, keys: Keys, site: _Site, events: "_Events") -> _Ports:
    """Subscribe, publish, declare this site alive and wait for the others (SiteFailure if they never come)."""
    realtime = cfg.clock == "realtime"   # real time: a stalled link drops, never blocks the loop
    # Real time: a flood on a key costs bounded CPU (lockstep runs as fast as it can: no rate to hold).
    rate_hz = RATE_PER_PERIOD * 1e9 / site.rs.period_ns if realtime else None
    inbox = link.subscribe(_inbound_key(cfg, keys, site.other), maxlen=INBOX_LEN, rate_hz=rate_hz, burst=INBOX_LEN)
    peer_status = link.subscribe(keys.status(site.other), maxlen=64, rate_hz=STATUS_RATE_HZ if realtime else None,
                                 burst=64)
    presence = link.watch_alive(keys.alive_any)
    proxy_status = None if cfg.direct else link.subscribe(keys.status("netem"), maxlen=16)
    outlet = link.publisher(keys.raw(cfg.site), block=not realtime)
    status = link.publisher(keys.status(cfg.site), block=not realtime)
    events.status = status
    link.declare_alive(keys.alive(cfg.site))
    needed = {site.other} | (set() if cfg.direct else {"netem"})
    if not presence.wait_for(lambda names: needed <= names, 30.0):
        raise SiteFailure(f"{', '.join(sorted(needed - presence.names()))} never came up")
    if not outlet.wait_matched(10.0):
        raise SiteFailure(f"nobody subscribes to {keys.raw(cfg.site)}")
    return _Ports(inbox, peer_status, presence, outlet, status, needed, proxy_status)


class _Receiver:
    """The receive half of a tick: decode what arrived, keep it in order, release what is due. In
    lockstep the samples are batches (teleop/net/wire.py), and before it waits for its peer it
    flushes what the site holds to send (`flush`).

    pending holds the accepted messages not yet due (real time: in arrival order; lockstep: a heap
    by (release, seq), as the in-process runner delivers them); seen the sequence numbers accepted
    lately (a second one is a duplicate: netem's duplicate=, or a replay); last_seq the newest;
    last_release the newest release time [ns] (FIFO, the default: every later message is released
    at or after it; under reorder=true that lookahead does not hold). A delivered message older
    than the sample held is not used (reordered): the sample never moves back. A message is
    accepted only if it is plausible (teleop/net/security.py, docs/security.md): one that lies
    about its time is counted as `future` and changes none of these.

    Time is the run's clock (teleop/net/clock.py): arrivals are recorded on it and, in real time,
    a sample's time is judged against the time since the start on it, so a step of this host's
    wall clock changes neither."""

    def __init__(self, cfg: SiteConfig, site: _Site, ports: _Ports, counters: _Counters, rejects, arrivals,
                 clock: RunClock, start_ns: int, link_setup: system.LinkSetup, flush: Callable[[], None]):
        self.cfg, self.site, self.ports, self.counters = cfg, site, ports, counters
        self.rejects, self.try_decode, self.arrivals = rejects, rejects.try_decode, arrivals
        self.realtime = cfg.clock == "realtime"
        self.flush = flush   # lockstep: send what the site holds before waiting for its peer
        rs = site.rs
        self.period_ns, self.clock, self.start_ns = rs.period_ns, clock, start_ns
        # The longest delays the link imposes (the bounds T, or more: Assumption 3 is reported, not
        # enforced; plus what the impairments add).
        longest = {d: system.longest_delay_s(rs, link_setup, d, wire.MAX_PAYLOAD_BYTES) for d in ("d1", "d2")}
        self.lookahead_ns = int(max(longest.values()) * 1e9) + 2 * rs.period_ns   # lockstep: how far the remote may lead
        # Per epoch of the inbound link, (carry, longest) [ns]: the proxy releases a message of it by
        # max(its time, carry) + longest (netem/proxy.py Direction.schedule). Epoch 0 is the starting
        # link; the proxy announces each later one (and the lookahead then in force) before any of
        # its messages, on its status key (learn).
        self.epochs = {0: (0, int(longest[site.inbound] * 1e9))}
        self.pending: deque | list = deque() if self.realtime else []
        self.seen = np.full(0, -1, np.int64)
        self.fit_seen()
        self.n_ticks = rs.n_ticks
        self.fifo = not link_setup.impair(site.inbound).reorder
        self.held_seq = -1
        self.last_seq = -1
        self.last_release = -1
        self.held_t_ns = -1
        self.due = np.nan if self.realtime else -1.0  # real time: lost messages leave no notice
        self.arrived = np.empty((INBOX_LEN, exchange.ARRIVED_WIDTH))   # delivered this tick (deliver)

    def take(self, j: int, t_ns: int) -> None:
        """Everything that arrived; in lockstep, wait until everything due by t_j is in hand
        (sending what this site holds first: its peer may need it to go on)."""
        inbox = self.ports.inbox
        while True:
            if not self.realtime and inbox.overflows:
                raise SiteFailure(f"inbound queue overflowed ({inbox.overflows} lost)")
            offset_ns = self.clock.offset_ns()   # the arrivals' wall-clock stamps, put on the run's clock
            now_ns = self.clock.now_ns() - self.start_ns if self.realtime else t_ns
            self.learn()
            for item in inbox.drain():
                for payload in self.rejects.messages(item.payload, batched=not self.realtime):
                    self.accept(payload, item.recv_wall_ns - offset_ns, now_ns)
            # Everything due by t_j is in hand once the remote's tick j is, or, FIFO, once a message
            # released after t_j is (later ones come no earlier): lookahead.
            if self.realtime or self.last_seq >= j or (self.fifo and self.last_release > t_ns):
                return
            self.flush()
            if not inbox.wait_for(lambda: len(inbox) > 0, WAIT_REMOTE_S):
                gone = self.ports.needed - self.ports.presence.names()
                raise SiteFailure(f"no message of tick {j} from {self.site.other} in "
                                  f"{WAIT_REMOTE_S:g} s" + (f" ({', '.join(sorted(gone))} gone)" if gone else ""))

    def accept(self, payload: bytes, recv_ns: int, now_ns: int) -> None:
        """Decode one message and, if it is plausible and new, keep it until it is due."""
        m = self.try_decode(payload)
        if m is None:
            return
        counters = self.counters
        if not self.plausible(m, now_ns) and not (self.learn() and self.plausible(m, now_ns)):
            self.rejects.reject("future")   # never makes a later genuine sample stale
            return
        if m.seq > self.n_ticks:
            counters.stale += 1   # beyond the run
            return
        slot = m.seq % self.seen.size
        if self.seen[slot] == m.seq:
            counters.duplicated += 1   # a copy (or a replay) of one already in hand
            return
        if m.seq <= self.last_seq - self.seen.size:
            counters.reordered += 1   # beyond the window: its slot may hold a later one
            return
        self.seen[slot] = m.seq
        self.last_seq = max(self.last_seq, m.seq)
        self.last_release = _release(m)
        if self.realtime:
            self.pending.append(m)
        else:
            heapq.heappush(self.pending, (self.last_release, m.seq, m))
        if not m.dropped:
            a = self.arrivals.row()
            a[0], a[1], a[2] = m.seq, m.wall_ns, recv_ns
            a[3] = (m.release_ns - m.t_ns) if m.release_ns is not None else 0
            self.arrivals.commit()

    def plausible(self, m: wire.StateMessage, now_ns: int) -> bool:
        """Neither its time nor its sequence number (tick index) ahead of the receiver's time now_ns
        by more than the clock skew (real time) or the lookahead (lockstep), nor held by the proxy
        longer than its epoch's bound allows (+ a period). A message of an epoch not announced
        (none from the proxy: a lost announcement, or a forger) is judged by the newest known."""
        limit = now_ns + (CLOCK_SKEW_NS if self.realtime else self.lookahead_ns)
        if m.t_ns > limit or m.seq * self.period_ns > limit:
            return False
        if m.release_ns is None:
            return True
        carry, longest = self.epochs.get(m.epoch) or self.epochs[max(self.epochs)]
        return m.release_ns <= max(m.t_ns, carry) + longest + self.period_ns

    def fit_seen(self) -> None:
        """seen[s % W] == s: sequence number s accepted. What a site accepts lies within the
        lookahead ahead of its tick and within its epoch's release bound behind it (plausible), so
        a window W over twice that span tells a copy from a new message over a run of any length;
        one more than W behind the newest accepted is older than any sample the site can still use
        (`reordered`). An epoch of longer delays widens the span: the window grows to it, keeping
        what it holds (W depends on the delays, never on the run's length)."""
        bound = max(longest for _, longest in self.epochs.values()) + self.period_ns
        span = (self.lookahead_ns + bound) // self.period_ns + 2
        size = max(SEEN_WINDOW, 1 << int(2 * span).bit_length())
        if size > self.seen.size:
            kept = self.seen[self.seen >= 0]
            self.seen = np.full(size, -1, np.int64)
            self.seen[kept % size] = kept

    def learn(self) -> bool:
        """Take the proxy's epoch announcements (netem/proxy.py Proxy._opened): the bound of each
        epoch of the inbound link, and the lockstep lookahead. Whether anything changed."""
        status = self.ports.proxy_status
        changed = False
        for item in [] if status is None else status.drain():
            try:
                a = wire.decode_obj(item.payload)
            except wire.WireError:
                continue
            if a.get("kind") != "epoch":
                continue   # (an acknowledgement of the other site's last messages)
            epoch, carry, longest, ahead = (a.get(k) for k in ("epoch", "carry_ns", "longest_ns", "lookahead_ns"))
            if not all(type(v) is int for v in (epoch, carry, longest, ahead)) or epoch < 1:
                continue
            if a.get("direction") == self.site.inbound and self.epochs.get(epoch) != (carry, longest):
                self.epochs[epoch] = (carry, longest)
                changed = True
            if ahead > self.lookahead_ns:
                self.lookahead_ns = ahead
                changed = True
        if changed:
            self.fit_seen()
        return changed

    def deliver(self, t_ns: int) -> int:
        """Move the messages due by t_ns into the rows of `arrived` (seq, t, body), in release order
        (then seq) as the in-process runner does; how many. The rows double when more are due at
        once than they hold (a lockstep backlog: under FIFO, a delay that falls by D releases D /
        period messages in one tick): their number is bounded by the delays, not the run's length."""
        n_arrived, pending, counters, arrived = 0, self.pending, self.counters, self.arrived
        while pending and (self.realtime or pending[0][0] <= t_ns):
            m = pending.popleft() if self.realtime else heapq.heappop(pending)[2]
            if not self.realtime and m.seq > self.due:
                self.due = float(m.seq)
            if m.dropped:
                counters.drop_notices += 1
                continue
            if m.seq <= self.held_seq:
                counters.reordered += 1   # older than the sample held: never moves back
                continue
            self.held_seq = m.seq
            counters.delivered += 1
            if n_arrived == len(arrived):
                arrived = self.arrived = np.concatenate((arrived, np.empty_like(arrived)))
            r = arrived[n_arrived]
            r[0], r[1] = m.seq, m.t_ns * 1e-9
            r[2], r[3] = m.pos
            r[4], r[5] = m.vel
            r[6], r[7] = m.wave
            r[8], r[9] = m.force
            r[10] = m.energy
            n_arrived += 1
            self.held_t_ns = m.t_ns
        return n_arrived


class _Liveness:
    """Whether the peers are there, as the supervisor sees it. In lockstep their liveliness does not
    drive virtual time (a dead peer stops the run in _Receiver.take); in real time a peer gone
    before saying done is lost."""

    def __init__(self, ports: _Ports, realtime: bool):
        self.ports, self.realtime = ports, realtime
        self.peer_done = False
        self.present_ns = 0

    def alive(self, t_ns: int) -> bool:
        if not self.realtime:
            return True
        ports = self.ports
        self.peer_done = self.peer_done or _said_done(ports.peer_status)
        if self.peer_done or ports.needed <= ports.presence.names():
            self.present_ns = t_ns
        # Gone = absent for GONE_AFTER_NS and without a goodbye: the goodbye and the token's end
        # travel on different threads, so allow them a moment to agree.
        return t_ns - self.present_ns < GONE_AFTER_NS


def _ticks(cfg: SiteConfig, rs, site: _Site, link_setup, prof, ports: _Ports, outputs: _Outputs,
           counters: _Counters, rejects, epoch_ns: int) -> int | None:
    """Every exchange tick of the run; the real-time drift at the end [ns] (None in lockstep)."""
    realtime = cfg.clock == "realtime"
    period_ns, n_sub = rs.period_ns, rs.scenario.run.substeps
    h = period_ns * 1e-9 / n_sub
    # The run's clock: the wall clock read once (the start agreed by it), then pacing's monotonic
    # clock (teleop/net/clock.py): a step of the wall clock mid-run moves no deadline and no stamp.
    clock = RunClock(mono_ns=time.perf_counter_ns)
    start_ns = clock.from_wall(epoch_ns)
    mono0 = clock.mono_at(start_ns)   # the common start on the monotonic clock
    # Lockstep: the states go out in batches, held until the site must wait for its peer.
    outlet = ports.outlet if realtime else transport.Batched(ports.outlet, wire.pack_batch, wire.MAX_BATCH)
    receiver = _Receiver(cfg, site, ports, counters, rejects, outputs.arrivals, clock, start_ns, link_setup,
                         outlet.flush)
    liveness = _Liveness(ports, realtime)
    held = np.zeros(BODY_WIDTH)   # the newest delayed sample (what the paper's controller uses)
    if link_setup.hold_initial:
        site.initial_remote(held)
    # used: what the controller uses (supervision; teleop/kernels/body.py); body: the message body
    used, ev, body = np.zeros(REMOTE_WIDTH), np.zeros(4), np.empty(BODY_WIDTH)
    site.outgoing(body)     # the state at t_0; each exchange writes the next one
    name, run_id, put, now = cfg.site, cfg.run_id, outlet.put, clock.now_ns
    recorder, events, status, timing = outputs.rows, outputs.events, ports.status, outputs.timing
    hands = site.hands
    if hands is not None:
        hands.start(lambda: (time.perf_counter_ns() - mono0) * 1e-9)
    for j in range(rs.n_ticks):
        t_ns = j * period_ns
        t0 = exchange.tick_time(j, period_ns)
        if realtime:
            timing.row()[0] = pacing.pace(mono0 + t_ns)
            timing.commit()
        if hands is not None:
            state = int(sv.link_state(site.sup))
            hands.tick(t0, state == sv.SAFE_STOP, sv.STATES[state], site.state, used)
        b = body.tolist()   # teleop/kernels/body.py: pos, rate, wave, force, energy
        put(wire.encode_state(run_id, name, j, t_ns, now(), b[0], b[1], b[2], b[3], None, 0, False,
                              b[4], b[5], b[6], b[7], b[8]))
        counters.sent += 1
        receiver.take(j, t_ns)
        n_arrived = receiver.deliver(t_ns)
        held_t_ns = receiver.held_t_ns
        row = recorder.row()
        site.step(receiver.arrived, n_arrived, held, t0, h, n_sub, liveness.alive(t_ns), prof,
                  (t_ns - held_t_ns) * 1e-9 if held_t_ns >= 0 else np.nan, receiver.due, used, ev, row, body)
        if ev[0]:
            events.add(t0, ev)
        recorder.commit()
        if j % 1000 == 0:
            # The epoch too: a restarted proxy learns the run's clock from it (netem/proxy.py).
            status.put(wire.encode_obj({"kind": "progress", "site": cfg.site, "t": t0, "epoch_ns": epoch_ns}))
    outlet.flush()
    return (time.perf_counter_ns() - mono0) - rs.n_ticks * period_ns if realtime else None


def _overflows(ports: _Ports) -> dict[str, int]:
    """What each of the site's bounded inboxes dropped when full (the oldest first): its peer's
    states (in lockstep the run fails at the first), its peer's and the proxy's status reports."""
    return {"inbound": ports.inbox.overflows, "peer_status": ports.peer_status.overflows,
            "proxy_status": 0 if ports.proxy_status is None else ports.proxy_status.overflows}


def _say_done(cfg: SiteConfig, site: _Site, ports: _Ports, sent: int) -> None:
    """Tell the peer and the proxy, with the count of messages sent; close only once the proxy has
    heard them all (or is gone): closing a session drops what is still in flight (seen in CI: a
    finished leader's last ~110 states never reached the proxy, whose counts then differed from the
    in-process run's). In lockstep, also wait until the peer is done too (or gone): a site may
    finish up to a delay ahead, and the peer still needs what it sends (seen on a loaded host: a
    finished follower's last ~300 states never left it)."""
    ports.status.put(wire.encode_obj({"kind": "done", "site": cfg.site, "sent": sent}))
    deadline = time.monotonic() + WAIT_REMOTE_S
    if ports.proxy_status is not None:
        while (not _heard(ports.proxy_status, cfg.site) and "netem" in ports.presence.names()
               and time.monotonic() < deadline):
            ports.proxy_status.wait_for(lambda: len(ports.proxy_status) > 0, 0.1)
    if cfg.clock == "realtime":
        return
    while (not _said_done(ports.peer_status) and site.other in ports.presence.names()
           and time.monotonic() < deadline):
        ports.peer_status.wait_for(lambda: len(ports.peer_status) > 0, 0.1)


def run(cfg: SiteConfig, scheduling: str = "normal") -> int:
    sc = scenario.load(cfg.scenario, cfg.overrides)
    rs = system.spec(sc, cfg.case, cfg.setting, cfg.seed, cfg.duration_s)
    link_setup = system.link(rs)
    site = _Leader(rs) if cfg.site == "leader" else _Follower(rs)
    if cfg.site == "leader":
        site.hands = live.open_for(sc, site.setup.operator_rows, cfg.out)
    prof = link_setup.delay(site.inbound).compiled()
    security.warn_if_insecure(cfg.site, cfg.secure is None)   # the input is valid: the run will start
    _warm_up(site, rs, prof)
    keys = Keys(cfg.run_id)
    conf = _session_config(cfg, keys)
    counters = _Counters()
    rejects = wire.RejectCounter(run_id=cfg.run_id, sender=site.other)
    outputs = _Outputs(cfg, rs, site)
    outcome = "failed"   # each way out below says how it ended (meta.json's outcome)
    meta = {"drift_ns": None, "scheduling": scheduling, "loop_cpu_s": None, "rate_limited": 0, "overflows": None}
    try:
        with transport.Link(conf) as link:
            ports = _join(cfg, link, keys, site, outputs.events)
            epoch_ns = _agree_start(cfg, ports.status, ports.peer_status)
            started()   # the loop runs on with the collector (teleop.errors.started)
            loop_cpu0 = time.process_time()  # meta.json's loop_cpu_s (make bench)
            try:
                meta["drift_ns"] = _ticks(cfg, rs, site, link_setup, prof, ports, outputs, counters, rejects, epoch_ns)
            finally:
                meta["loop_cpu_s"] = time.process_time() - loop_cpu0
                meta["rate_limited"] = ports.inbox.limited + ports.peer_status.limited
                meta["overflows"] = _overflows(ports)
            _say_done(cfg, site, ports, counters.sent)
        outcome = "completed"
    except (SystemExit, KeyboardInterrupt):   # SIGTERM (process.install_sigterm_handler), Ctrl-C
        outcome = "terminated"
        raise
    except (RunFailure, *USER_ERRORS) as exc:
        outcome = f"failed: {exc}"
        raise
    except BaseException as exc:
        outcome = f"failed: internal error: {describe(exc)}"
        raise
    finally:
        if site.hands is not None:
            site.hands.close()   # the device or page released, the operator stream written
        outputs.close(cfg, rs, site, outcome, counters, rejects, meta)
    return 0


class _Events:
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


def _heard(proxy_status, site: str) -> bool:
    """Whether the proxy acknowledged every message `site` sent (netem/proxy.py acknowledge)."""
    for item in proxy_status.drain():
        try:
            report = wire.decode_obj(item.payload)
        except wire.WireError:
            continue
        if report.get("kind") == "heard" and report.get("site") == site:
            return True
    return False


def _said_done(peer_status) -> bool:
    for item in peer_status.drain():
        try:
            if wire.decode_obj(item.payload).get("kind") == "done":
                return True
        except wire.WireError:
            continue
    return False


def _warm_up(site, rs, prof) -> None:
    """Load (or compile) the kernels before joining, on copies: a cold first tick must not look
    like a dead peer to the other site."""
    state, c = site.state.copy(), site.c.copy()
    sup, kf, chan = site.sup.copy(), site.kf.copy(), site.chan.copy()
    arrived = np.zeros((1, exchange.ARRIVED_WIDTH))
    for alive, due in ((True, -1.0), (False, np.nan)):
        site.step(arrived, 1, np.zeros(BODY_WIDTH), 0.0, 1e-4, 1, alive, prof, 0.0, due, np.empty(REMOTE_WIDTH),
                  np.zeros(4), trajectory.records(FLUSH_ROWS, site.width)[0], np.empty(BODY_WIDTH))
    site.outgoing(np.empty(BODY_WIDTH))
    site.sup[:], site.kf[:], site.chan[:] = sup, kf, chan
    exchange.tick_time(0, rs.period_ns)
    site.state[:], site.c[:] = state, c


def _release(m: wire.StateMessage) -> int:
    """When a message is due: the proxy's stamp, or its send time in direct mode (no delay)."""
    return m.t_ns if m.release_ns is None else m.release_ns


def _agree_start(cfg: SiteConfig, status: transport.Outlet, starts) -> int:
    """The common start (wall ns): the leader announces it on its status key, the follower waits for it."""
    if cfg.site == "leader":
        epoch = time.time_ns() + START_LEAD_NS
        for _ in range(3):
            status.put(wire.encode_obj({"kind": "start", "site": "leader", "epoch_ns": epoch}))
            time.sleep(0.02)
        return epoch
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        item = starts.get(timeout_s=0.5)
        if item is None:
            continue
        try:
            obj = wire.decode_obj(item.payload)
        except wire.WireError:
            continue
        if obj.get("kind") == "start" and isinstance(obj.get("epoch_ns"), int):
            return obj["epoch_ns"]
    raise SiteFailure("the leader never announced the start")


def add_site_args(p) -> None:
    """The flags every site program takes (same names, same meaning)."""
    p.add_argument("--scenario", type=Path, required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE")
    p.add_argument("--case")
    p.add_argument("--setting", metavar="SCHEME", help="control scheme (teleop schemes); default: the scenario's")
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--clock", choices=CLOCKS, default="realtime")
    p.add_argument("--direct", action="store_true", help="no proxy: the leader listens, the follower connects")
    p.add_argument("--out", type=Path, required=True)
    security.add_security_args(p, "this site's")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or ulimit -r >= N)")
    add_rerun_args(p, default="off")
    record.add_record_args(p)


def site_main(site: str, argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=f"python -m {site}_site", description=f"The {site} site process.")
    add_site_args(p)
    a = p.parse_args(argv)
    try:
        cfg = SiteConfig(site, a.scenario, tuple(a.overrides), a.case, a.setting, a.seed, a.duration,
                         a.run_id, tuple(a.connect) or (transport.DEFAULT_ENDPOINT,),
                         tuple(a.listen) or (transport.DEFAULT_ENDPOINT,), a.clock, a.direct, a.out, a.secure,
                         a.rerun, a.rt_priority, record.level(a.record))
        Keys(cfg.run_id)
        security.secured(cfg.secure, site)
        if cfg.direct and site == "leader":
            transport.check_listen(cfg.listen)
        scheduling = pacing.use_priority(cfg.rt_priority)  # before Zenoh starts its threads: they inherit it
    except USER_ERRORS as exc:
        print(f"{site}: error: {exc}", file=sys.stderr)
        return 2
    if cfg.secure is not None:
        transport.log_to_stderr()
    process.install_sigterm_handler()
    pacing.tighten_timer_slack()  # likewise
    try:
        return run(cfg, scheduling)
    except USER_ERRORS as exc:
        print(f"{site}: error: {exc}", file=sys.stderr)
        return 2
    except RunFailure as exc:   # SiteFailure, TransportError: the run could not go on
        print(f"{site}: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:   # a bug: its traceback beside the site's outputs
        return report_bug(site, exc, cfg.out)
