"""The receive half of a site's tick: decode what arrived, judge it plausible against the link's
epochs (learnt from the proxy's announcements), tell copies from new messages, keep the accepted
ones in order and release those due, as the in-process runner delivers them."""

import heapq
import math
from collections import deque
from collections.abc import Callable

import numpy as np

from teleop.config import system
from teleop.link import exchange
from teleop.net import wire
from teleop.net.clock import RunClock
from teleop.net.security import CLOCK_SKEW_NS
from teleop.site.config import SiteConfig, SiteFailure
from teleop.site.outputs import Counters, Recorder
from teleop.site.ports import INBOX_LEN, WAIT_REMOTE_S, Ports
from teleop.site.sites import Site

SEEN_WINDOW = 1 << 14   # sequence numbers a site remembers, at least (Receiver.seen: 128 KB)


def _release(m: wire.StateMessage) -> int:
    """When a message is due: the proxy's stamp, or its send time in direct mode (no delay)."""
    return m.t_ns if m.release_ns is None else m.release_ns



class Receiver:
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

    def __init__(self, cfg: SiteConfig, site: Site, ports: Ports, counters: Counters, rejects, arrivals: Recorder,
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
        # max(its time, carry) + longest (netem/direction.py Direction.schedule). Epoch 0 is the starting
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
        self.delay_ns = -1   # the newest sample's achieved delay: its sending to its arrival (-1: none yet)
        self.due = np.nan if self.realtime else -1.0  # real time: lost messages leave no notice
        self.arrived = np.empty((INBOX_LEN, exchange.ARRIVED_WIDTH))   # delivered this tick (deliver)

    @property
    def delay_s(self) -> float:
        """The newest sample's achieved delay [s] (each site's run clock): the inbound delay now; NaN
        before one."""
        return self.delay_ns * 1e-9 if self.delay_ns >= 0 else math.nan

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
            self.delay_ns = recv_ns - m.wall_ns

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



