"""A site as a networked process: the same site step as the in-process runner, fed by Zenoh.

Per exchange tick j, as in teleop/runner.py:
1. send the site's state at t_j (seq = j) on its raw key (the proxy delays it);
2. take the latest remote sample due by t_j:
   - lockstep (virtual time): the proxy stamps each message with its release time and forwards
     it at once (drop notices included); the site waits until it holds the remote's message of
     tick j (every later one is released after t_j, since d ≥ 0), then releases those due;
   - realtime: ticks are paced by absolute wall-clock deadlines from a common start; the proxy
     holds each message until its release, and the site takes whatever has arrived;
3. integrate its plant and controller to t_{j+1} (leader_tick or follower_tick).
Records stream to disk (rows.f64, timing.f64) so memory stays flat; meta.json closes the run.
"""

import json
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from follower_site import site as fsite
from leader_site import site as lsite
from teleop import exchange, scenario, system, trajectory, transport, wire
from teleop import supervision as sv
from teleop import pacing, recording
from teleop.recording import RerunSink, add_rerun_args
from teleop.runner import tick_time

CLOCKS = ("realtime", "lockstep")
START_LEAD_NS = 300_000_000   # realtime: the common start is announced this far ahead
WAIT_REMOTE_S = 10.0          # lockstep: longest wait for a remote tick before giving up
FLUSH_ROWS = 1000
GONE_AFTER_NS = 10_000_000    # realtime: a peer missing this long (not having said done) is gone
INBOX_LEN = 8192              # > the longest lookahead (T/period = 1150 ticks at s6)


class SiteFailure(RuntimeError):
    """The run cannot go on (the other site or the proxy is gone); the message says which."""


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
    rerun: RerunSink = RerunSink()  # where the Rerun recording goes (teleop/recording.py)
    rt_priority: int | None = None  # SCHED_FIFO priority (teleop/pacing.py); None: the normal scheduler


class _Site:
    """What differs between the two sites: their plant, controller, message body and exchange
    function (teleop/exchange.py). The rest of a tick (receive, supervise, record) is common and
    below."""

    name: str
    other: str
    inbound: str

    def __init__(self, rs, setup, state, W, width, exchange, static):
        self.rs, self.setup, self.state, self.W = rs, setup, state, W
        self.supervision = system.supervision(rs, self.name)
        self.sup, self.kf = sv.new_state(self.supervision)
        self.width = width
        self._exchange = exchange
        self._static = (*static, self.supervision)   # the exchange arguments fixed over a run

    def step(self, arrived, n_arrived, held, t0, h, n_sub, alive, prof, age, due, used, ev, row, out):
        """One exchange tick after the receive: teleop.exchange, one compiled call."""
        return self._exchange(arrived, n_arrived, held, self.state, self.W, *self._static, self.sup, self.kf,
                              t0, h, n_sub, alive, prof[0], prof[1], prof[2], prof[3], age, due, used, ev, row, out)


class _Leader(_Site):
    name, other, inbound = "leader", "follower", "d1"

    def __init__(self, rs):
        S = system.leader(rs)
        super().__init__(rs, S, S.x0.copy(), system.weights(rs)[0], trajectory.LEADER_WIDTH, exchange.leader_exchange,
                         (S.plant, S.control, S.tau_h_windows))

    def outgoing(self, out):
        lsite.outgoing(self.state, out)

    def initial_remote(self, out):
        other = system.follower(self.rs)
        fsite.outgoing(other.s0, other.control, out)


class _Follower(_Site):
    name, other, inbound = "follower", "leader", "d2"

    def __init__(self, rs):
        S = system.follower(rs)
        super().__init__(rs, S, S.s0.copy(), system.weights(rs)[1], trajectory.FOLLOWER_WIDTH,
                         exchange.follower_exchange,
                         (S.plant, S.control, S.f_e_windows))

    def outgoing(self, out):
        fsite.outgoing(self.state, self.setup.control, out)

    def initial_remote(self, out):
        lsite.outgoing(system.leader(self.rs).x0, out)


@dataclass
class _Counters:
    sent: int = 0
    delivered: int = 0
    drop_notices: int = 0
    stale: int = 0                 # replayed or out-of-order sequence numbers
    lateness_ns: list = field(default_factory=list)


class _Recorder:
    """Rows appended to DIR/rows.f64 in blocks: a bounded buffer, a file that grows.

    sink(first, block, wall_ns), if given, also receives each flushed block (n, width), the index
    of its first row and the wall clock [ns] at which each row was committed (n,); step(), if
    given, runs once per row (the sink's share of work in each tick)."""

    def __init__(self, path: Path, width: int, dtype=np.float64, sink=None, step=None):
        self.fh = open(path, "wb")
        self.buf = np.empty((FLUSH_ROWS, width), dtype=dtype)
        self.n = 0
        self.total = 0
        self.sink, self.step = sink, step
        self.wall_ns = np.empty(FLUSH_ROWS, dtype=np.int64) if sink is not None else None

    def row(self) -> np.ndarray:
        return self.buf[self.n]

    def commit(self):
        if self.sink is not None:
            self.wall_ns[self.n] = time.time_ns()
            if self.step is not None:
                self.step()
        self.n += 1
        self.total += 1
        if self.n == FLUSH_ROWS:
            self.flush()

    def flush(self):
        n, self.n = self.n, 0
        self.fh.write(self.buf[:n].tobytes())
        self.fh.flush()
        if self.sink is not None and n:
            self.sink(self.total - n, self.buf[:n], self.wall_ns[:n])

    def close(self):
        self.flush()
        self.fh.close()


def _inbound_key(cfg: SiteConfig, keys: transport.Keys, other: str) -> str:
    return keys.raw(other) if cfg.direct else keys.delivered(cfg.site)


def run(cfg: SiteConfig, scheduling: str = "normal") -> int:
    sc = scenario.load(cfg.scenario, cfg.overrides)
    rs = system.spec(sc, cfg.case, cfg.setting, cfg.seed, cfg.duration_s)
    link_setup = system.link(rs)
    site = _Leader(rs) if cfg.site == "leader" else _Follower(rs)
    prof = link_setup.delay(site.inbound).compiled()
    _warm_up(site, rs, prof)
    keys = transport.keys(cfg.run_id)
    router = cfg.direct and cfg.site == "leader"
    tls = transport.secured(cfg.secure, cfg.site)
    conf = transport.make_config("router" if router else "client", () if router else cfg.connect,
                                 cfg.listen if router else (), connect_timeout_ms=10_000, tls=tls,
                                 access=transport.access_control(keys, hub="leader") if tls and router else None)
    cfg.out.mkdir(parents=True, exist_ok=True)
    period_ns, n_sub = rs.period_ns, sc.run.substeps
    h = period_ns * 1e-9 / n_sub
    counters = _Counters()
    rejects = wire.RejectCounter(run_id=cfg.run_id, sender=site.other)
    rec = recording.open_recording(cfg.rerun, cfg.run_id, cfg.out, cfg.site, blueprint=cfg.site == "leader")
    columns = trajectory.LEADER_COLUMNS if cfg.site == "leader" else trajectory.FOLLOWER_COLUMNS
    sitelog = recording.SiteLog(rec, cfg.site, columns, recording.Geometry.of(rs), period_ns) if rec else None
    recorder = _Recorder(cfg.out / "rows.f64", site.width, sink=sitelog and sitelog.rows, step=sitelog and sitelog.step)
    arrivals = _Recorder(cfg.out / "arrivals.i64", 4, np.int64)  # seq, send wall, receive wall, imposed delay [ns]
    timing = open(cfg.out / "timing.f64", "wb")
    events = _Events(cfg.out / "events.jsonl", cfg.site)
    events.rerun = rec
    outcome = "completed"
    drift_ns = None
    loop_cpu0 = None  # process CPU time at the first tick: meta.json's loop_cpu_s (make bench)
    try:
        with transport.Link(conf) as link:
            inbox = link.subscribe(_inbound_key(cfg, keys, site.other), maxlen=INBOX_LEN)
            peer_status = link.subscribe(keys.status(site.other), maxlen=64)
            presence = link.watch_alive(keys.alive_any)
            realtime = cfg.clock == "realtime"   # real time: a stalled link drops, never blocks the loop
            outlet = link.publisher(keys.raw(cfg.site), block=not realtime)
            status = link.publisher(keys.status(cfg.site), block=not realtime)
            events.status = status
            link.declare_alive(keys.alive(cfg.site))
            needed = {site.other} | (set() if cfg.direct else {"netem"})
            if not presence.wait_for(lambda names: needed <= names, 30.0):
                raise SiteFailure(f"{cfg.site}: {', '.join(sorted(needed - presence.names()))} never came up")
            if not outlet.wait_matched(10.0):
                raise SiteFailure(f"{cfg.site}: nobody subscribes to {keys.raw(cfg.site)}")
            epoch_ns = _agree_start(cfg, status, peer_status)
            held = np.zeros(4)      # the newest delayed sample (what the paper's controller uses)
            if link_setup.hold_initial:
                site.initial_remote(held)
            used = np.empty(4)      # what the controller uses (teleop/supervision.py)
            ev = np.zeros(4)
            body = np.empty(4)
            site.outgoing(body)     # the state at t_0; each exchange writes the next one
            arrived = np.empty((INBOX_LEN, exchange.ARRIVED_WIDTH))  # delivered this tick: seq, t, body
            pending: deque = deque()
            last_seq = -1
            last_release = -1  # FIFO: every later message is released at or after this [ns]
            held_t_ns = -1
            due = np.nan if realtime else -1.0  # real time: lost messages leave no notice
            peer_done = False
            present_ns = 0
            name, run_id = cfg.site, cfg.run_id
            put, drain, try_decode = outlet.put, inbox.drain, rejects.try_decode
            mono0 = time.perf_counter_ns() + (epoch_ns - time.time_ns())
            loop_cpu0 = time.process_time()
            for j in range(rs.n_ticks):
                t_ns = j * period_ns
                t0 = tick_time(j, period_ns)
                if realtime:
                    counters.lateness_ns.append(pacing.pace(mono0 + t_ns))
                put(wire.encode_state(run_id, name, j, t_ns, time.time_ns(), float(body[0]), float(body[1]),
                                      float(body[2]), float(body[3])))
                counters.sent += 1
                # Receive: everything that arrived; in lockstep, wait for the remote's tick j.
                while True:
                    if not realtime and inbox.overflows:
                        raise SiteFailure(f"{cfg.site}: inbound queue overflowed ({inbox.overflows} lost)")
                    for item in drain():
                        m = try_decode(item.payload)
                        if m is None:
                            continue
                        if m.seq <= last_seq:
                            counters.stale += 1
                            continue
                        last_seq = m.seq
                        last_release = _release(m)
                        pending.append(m)
                        if not m.dropped:
                            a = arrivals.row()
                            a[0], a[1], a[2] = m.seq, m.wall_ns, item.recv_wall_ns
                            a[3] = (m.release_ns - m.t_ns) if m.release_ns is not None else 0
                            arrivals.commit()
                    # Everything due by t_j is in hand once the remote's tick j is, or once a message
                    # released after t_j is (FIFO: later ones come no earlier): lookahead.
                    if realtime or last_seq >= j or last_release > t_ns:
                        break
                    if not inbox.wait_for(lambda: len(inbox) > 0, WAIT_REMOTE_S):
                        gone = needed - presence.names()
                        raise SiteFailure(f"{cfg.site}: no message of tick {j} from {site.other} in {WAIT_REMOTE_S:g} s"
                                          + (f" ({', '.join(sorted(gone))} gone)" if gone else ""))
                n_arrived = 0
                while pending and (realtime or _release(pending[0]) <= t_ns):
                    m = pending.popleft()
                    if not realtime:
                        due = float(m.seq)
                    if m.dropped:
                        counters.drop_notices += 1
                        continue
                    counters.delivered += 1
                    r = arrived[n_arrived]
                    r[0], r[1] = m.seq, m.t_ns * 1e-9
                    r[2], r[3] = m.pos
                    r[4], r[5] = m.vel
                    n_arrived += 1
                    held_t_ns = m.t_ns
                # Supervise: in lockstep the peers' liveliness does not drive virtual time (a dead
                # peer stops the run above); in real time a peer gone before saying done is lost.
                if realtime:
                    peer_done = peer_done or _said_done(peer_status)
                    if peer_done or needed <= presence.names():
                        present_ns = t_ns
                    # Gone = absent for GONE_AFTER_NS and without a goodbye: the goodbye and the
                    # token's end travel on different threads, so allow them a moment to agree.
                    alive = t_ns - present_ns < GONE_AFTER_NS
                else:
                    alive = True
                row = recorder.row()
                site.step(arrived, n_arrived, held, t0, h, n_sub, alive, prof,
                          (t_ns - held_t_ns) * 1e-9 if held_t_ns >= 0 else np.nan, due, used, ev, row, body)
                if ev[0]:
                    events.add(t0, ev)
                recorder.commit()
                if j % 1000 == 0:
                    status.put(wire.encode_obj({"kind": "progress", "site": cfg.site, "t": t0}))
            if realtime:
                drift_ns = (time.perf_counter_ns() - mono0) - rs.n_ticks * period_ns
            status.put(wire.encode_obj({"kind": "done", "site": cfg.site}))
            if not realtime:
                # Close only once the peer is done too (or gone): a site may finish up to a delay
                # ahead, and closing drops what it still has in flight, which the peer needs (seen
                # on a loaded host: a finished follower's last ~300 states never left it).
                deadline = time.monotonic() + WAIT_REMOTE_S
                while (not _said_done(peer_status) and site.other in presence.names()
                       and time.monotonic() < deadline):
                    peer_status.wait_for(lambda: len(peer_status) > 0, 0.1)
    except SystemExit:
        outcome = "terminated"
        raise
    finally:
        recorder.close()
        if rec is not None:
            rec.event(recorder.total * period_ns * 1e-9, time.time_ns(), cfg.site, f"{cfg.site}: {outcome}")
            rec.close()
        arrivals.close()
        events.close()
        timing.write(np.asarray(counters.lateness_ns, dtype=np.float64).tobytes())
        timing.close()
        meta = {"site": cfg.site, "run_id": cfg.run_id, "clock": cfg.clock, "outcome": outcome,
                "rows": recorder.total, "width": site.width, "sent": counters.sent,
                "delivered": counters.delivered, "drop_notices": counters.drop_notices,
                "stale": counters.stale, "rejected": rejects.rejected, "rejected_by_reason": rejects.counts(),
                "lost_by_gap": int(sv.lost_count(site.sup)), "link_state": sv.STATES[int(sv.link_state(site.sup))],
                "drift_ns": drift_ns, "scheduling": scheduling,
                "loop_cpu_s": None if loop_cpu0 is None else time.process_time() - loop_cpu0,
                # What the run was, so that `teleop assemble DIR` can rebuild it from the outputs alone.
                "spec": {"scenario": str(cfg.scenario), "overrides": list(cfg.overrides), "case": rs.case,
                         "setting": rs.setting, "seed": rs.seed, "duration_s": rs.duration_s, "direct": cfg.direct}}
        (cfg.out / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    return 0


class _Events:
    """Link-state transitions: appended to DIR/events.jsonl as they happen (flushed, so the
    launcher can print them live), published on the site's status key, alerts on stderr."""

    def __init__(self, path: Path, site: str):
        self.fh = open(path, "w")
        self.site = site
        self.status = None
        self.rerun = None

    def add(self, t: float, ev: np.ndarray) -> None:
        e = {**sv.event(t, self.site, ev), "wall_ns": time.time_ns()}
        self.fh.write(json.dumps(e) + "\n")
        self.fh.flush()
        if self.rerun is not None:
            self.rerun.link_event(e)
        if self.status is not None:
            self.status.put(wire.encode_obj({"kind": "link", **e}))
        if e["to"] == "safe_stop":
            what = "robot stopping" if self.site == "follower" else "ALERT operator: follower out of reach, device held"
            print(f"{self.site}: link down at t = {t:.3f} s ({e['reason']}): {what}", file=sys.stderr, flush=True)
        elif e["to"] == "ok" and e["from"] == "recovering":
            print(f"{self.site}: link recovered at t = {t:.3f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        self.fh.close()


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
    state, W = site.state.copy(), site.W.copy()
    sup, kf = site.sup.copy(), site.kf.copy()
    arrived = np.zeros((1, exchange.ARRIVED_WIDTH))
    for alive, due in ((True, -1.0), (False, np.nan)):
        site.step(arrived, 1, np.zeros(4), 0.0, 1e-4, 1, alive, prof, 0.0, due, np.empty(4), np.zeros(4),
                  np.empty(site.width), np.empty(4))
    site.outgoing(np.empty(4))
    site.sup[:], site.kf[:] = sup, kf
    tick_time(0, rs.period_ns)
    site.state[:], site.W[:] = state, W


def _release(m: wire.StateMessage) -> int:
    """When a message is due: the proxy's stamp, or its send time in direct mode (no delay)."""
    return m.t_ns if m.release_ns is None else m.release_ns


def _agree_start(cfg: SiteConfig, status: transport.Outlet, starts) -> int:
    """The common start (wall ns): the leader announces it on its status key, the follower waits for it."""
    if cfg.site == "leader":
        epoch = time.time_ns() + START_LEAD_NS
        for _ in range(3):
            status.put(wire.encode_obj({"kind": "start", "epoch_ns": epoch}))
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
    raise SiteFailure("follower: the leader never announced the start")


def add_site_args(p) -> None:
    """The flags every site program takes (same names, same meaning)."""
    p.add_argument("--scenario", type=Path, required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="TABLE.KEY=VALUE")
    p.add_argument("--case")
    p.add_argument("--setting", choices=scenario.SETTINGS)
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float)
    p.add_argument("--run-id", required=True)
    p.add_argument("--connect", action="append", default=[], help="Zenoh endpoint to connect to (repeatable)")
    p.add_argument("--listen", action="append", default=[], help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--clock", choices=CLOCKS, default="realtime")
    p.add_argument("--direct", action="store_true", help="no proxy: the leader listens, the follower connects")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--secure", type=Path, metavar="CERTDIR",
                   help="TLS with this site's certificate from CERTDIR (teleop certs); endpoints become tls/")
    p.add_argument("--rt-priority", type=int, metavar="N",
                   help="run under SCHED_FIFO at priority N (1..99; needs CAP_SYS_NICE or ulimit -r >= N)")
    add_rerun_args(p, default="off")


def site_main(site: str, argv: list[str] | None = None) -> int:
    import argparse

    from teleop.cli import USER_ERRORS

    p = argparse.ArgumentParser(prog=f"python -m {site}_site", description=f"The {site} site process.")
    add_site_args(p)
    a = p.parse_args(argv)
    try:
        cfg = SiteConfig(site, a.scenario, tuple(a.overrides), a.case, a.setting, a.seed, a.duration,
                         a.run_id, tuple(a.connect) or (transport.DEFAULT_ENDPOINT,),
                         tuple(a.listen) or (transport.DEFAULT_ENDPOINT,), a.clock, a.direct, a.out, a.secure,
                         a.rerun, a.rt_priority)
        transport.keys(cfg.run_id)
        transport.secured(cfg.secure, site)
        scheduling = pacing.use_priority(cfg.rt_priority)  # before Zenoh starts its threads: they inherit it
    except ValueError as exc:
        print(f"{site}: error: {exc}", file=sys.stderr)
        return 2
    if cfg.secure is not None:
        transport.log_to_stderr()
    transport.install_sigterm_handler()
    pacing.tighten_timer_slack()  # likewise
    try:
        return run(cfg, scheduling)
    except USER_ERRORS as exc:
        print(f"{site}: error: {exc}", file=sys.stderr)
        return 2
    except (SiteFailure, transport.TransportError) as exc:
        print(f"{site}: {exc}", file=sys.stderr)
        return 1
