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

This module runs the ticks (_ticks) and the process (run, site_main); the parts it drives live
beside it: config (SiteConfig), sites (the two sites' kernels), ports (joining the link, the
start, presence, done), receiver (step 2) and outputs (the row files, events, meta.json).
"""

import argparse
import sys
import time

import numpy as np

from teleop.config import scenario, system
from teleop.errors import USER_ERRORS, RunFailure, outcome_of, report_bug, started
from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH
from teleop.link import exchange
from teleop.link import supervision as sv
from teleop.net import flags, pacing, process, security, transport, wire
from teleop.net.clock import RunClock
from teleop.net.keys import Keys
from teleop.operator import console, live, sources
from teleop.recording import add_rerun_args
from teleop.results import record, trajectory
from teleop.site.course import CourseView
from teleop.site.config import SiteConfig
from teleop.site.outputs import FLUSH_ROWS, Counters, Outputs
from teleop.site.ports import Liveness, Ports, agree_start, join, overflows, say_done, session_config
from teleop.site.receiver import Receiver
from teleop.site.sites import Follower, Leader, Site

# The follower's own report (Follower.truth) goes this often on its status key when the run has a
# live operator: the console's d2 and the experimenter's ghost, at about the page's redraw rate.
REPORT_HZ = 20.0

def _warm_up(site, rs, prof) -> None:
    """Load (or compile) the kernels before joining, on copies: a cold first tick must not look
    like a dead peer to the other site."""
    saved = [a.copy() for a in site.mutable()]
    arrived = np.zeros((1, exchange.ARRIVED_WIDTH))
    for alive, due in ((True, -1.0), (False, np.nan)):
        site.step(arrived, 1, np.zeros(BODY_WIDTH), 0.0, 1e-4, 1, alive, prof, 0.0, due, np.empty(REMOTE_WIDTH),
                  np.zeros(4), trajectory.records(FLUSH_ROWS, site.width)[0], np.empty(BODY_WIDTH))
    site.outgoing(np.empty(BODY_WIDTH))
    for a, was in zip(site.mutable(), saved):
        a[:] = was
    exchange.tick_time(0, rs.period_ns)



def _ticks(cfg: SiteConfig, rs, site: Site, link_setup, prof, ports: Ports, outputs: Outputs,
           counters: Counters, rejects, start_wall_ns: int) -> int | None:
    """Every exchange tick of the run; the real-time drift at the end [ns] (None in lockstep)."""
    realtime = cfg.clock == "realtime"
    period_ns, n_sub = rs.period_ns, rs.scenario.run.substeps
    h = period_ns * 1e-9 / n_sub
    # The run's clock: the wall clock read once (the start agreed by it), then pacing's monotonic
    # clock (teleop/net/clock.py): a step of the wall clock mid-run moves no deadline and no stamp.
    clock = RunClock(mono_ns=time.perf_counter_ns)
    start_ns = clock.from_wall(start_wall_ns)
    mono0 = clock.mono_at(start_ns)   # the common start on the monotonic clock
    # Lockstep: the states go out in batches, held until the site must wait for its peer.
    outlet = ports.outlet if realtime else transport.Batched(ports.outlet, wire.pack_batch, wire.MAX_BATCH)
    receiver = Receiver(cfg, site, ports, counters, rejects, outputs.arrivals, clock, start_ns, link_setup,
                         outlet.flush)
    liveness = Liveness(ports, realtime)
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
        liveness.reports = hands.report
    # The follower reports to the live operator's console (0: no report).
    report_every = round(1e9 / (REPORT_HZ * period_ns)) if cfg.site == "follower" and _live(rs.scenario) else 0
    for j in range(rs.n_ticks):
        t_ns = j * period_ns
        t0 = exchange.tick_time(j, period_ns)
        if realtime:   # wait for t_j's deadline; its lateness recorded
            timing.row()[0] = pacing.pace(mono0 + t_ns)
            timing.commit()
        if hands is not None:   # the live operator's input for t_j, told the link's state and d1 now
            state = int(sv.link_state(site.sup))
            hands.tick(t0, state == sv.SAFE_STOP, sv.STATES[state], site.state, used, receiver.delay_s)
        # 1. send the state at t_j
        b = body.tolist()   # teleop/kernels/body.py: pos, rate, wave, force, energy
        put(wire.encode_state(run_id, name, j, t_ns, now(), b[0], b[1], b[2], b[3], None, 0, False,
                              b[4], b[5], b[6], b[7], b[8]))
        counters.sent += 1
        # 2. take the remote samples due by t_j
        receiver.take(j, t_ns)
        n_arrived = receiver.deliver(t_ns)
        held_t_ns = receiver.held_t_ns
        # 3. supervise and integrate to t_{j+1}: the row of t_j and the next state written
        row = recorder.row()
        site.step(receiver.arrived, n_arrived, held, t0, h, n_sub, liveness.alive(t_ns), prof,
                  (t_ns - held_t_ns) * 1e-9 if held_t_ns >= 0 else np.nan, receiver.due, used, ev, row, body)
        if ev[0]:
            events.add(t0, ev)
        recorder.commit()
        if report_every and j % report_every == 0:
            status.put(wire.encode_obj(site.truth(t0, receiver.delay_s)))
        if j % 1000 == 0:
            # The epoch too: a restarted proxy learns the run's clock from it (netem/proxy.py).
            status.put(wire.encode_obj({"kind": "progress", "site": cfg.site, "t": t0, "start_wall_ns": start_wall_ns}))
    outlet.flush()
    return (time.perf_counter_ns() - mono0) - rs.n_ticks * period_ns if realtime else None



def run(cfg: SiteConfig, scheduling: str = "normal") -> int:
    sc = scenario.load(cfg.scenario, cfg.overrides)
    rs = system.spec(sc, cfg.case, cfg.scheme, cfg.seed, cfg.duration_s)
    link_setup = system.link(rs)
    site = Leader(rs) if cfg.site == "leader" else Follower(rs)
    if cfg.site == "leader":
        site.hands = live.open_for(sc, site.setup.operator_rows, cfg.out, _serving(cfg),
                                   CourseView(sc) if sc.task.active else None)
    prof = link_setup.delay(site.inbound).compiled()
    security.warn_if_insecure(cfg.site, cfg.secure is None)   # the input is valid: the run will start
    _warm_up(site, rs, prof)
    keys = Keys(cfg.run_id)
    conf = session_config(cfg, keys)
    counters = Counters()
    rejects = wire.RejectCounter(run_id=cfg.run_id, sender=site.other)
    outputs = Outputs(cfg, rs, site)
    outcome = "failed"   # each way out below says how it ended (meta.json's outcome)
    meta = {"drift_ns": None, "scheduling": scheduling, "loop_cpu_s": None, "rate_limited": 0, "overflows": None}
    try:
        with transport.Link(conf) as link:
            ports = join(cfg, link, keys, site, outputs.events)
            start_wall_ns = agree_start(cfg, ports.status, ports.peer_status)
            started()   # the loop runs on with the collector (teleop.errors.started)
            loop_cpu0 = time.process_time()  # meta.json's loop_cpu_s (make bench)
            try:
                meta["drift_ns"] = _ticks(cfg, rs, site, link_setup, prof, ports, outputs, counters, rejects, start_wall_ns)
            finally:
                meta["loop_cpu_s"] = time.process_time() - loop_cpu0
                meta["rate_limited"] = ports.inbox.limited + ports.peer_status.limited
                meta["overflows"] = overflows(ports)
            say_done(cfg, site, ports, counters.sent)
        outcome = "completed"
    except BaseException as exc:
        outcome = outcome_of(exc)
        raise
    finally:
        if site.hands is not None:
            site.hands.close()   # the device or page released, the operator stream written
        outputs.close(cfg, rs, site, outcome, counters, rejects, meta)
    return 0



def _live(sc) -> bool:
    """Whether the run's operator source is a live one (a person at the leader)."""
    return sources.kind_of(sc.operator.source, f"{sc.source}: [operator] source")[0].live


def _serving(cfg: SiteConfig) -> console.Serving:
    """Where the leader's console listens: cfg.console_bind, over TLS with the leader's certificate
    of the run when that is not loopback and the run is secured."""
    if cfg.console_bind in ("127.0.0.1", "::1") or cfg.secure is None:
        return console.Serving(cfg.console_bind)
    files = security.TlsFiles.in_dir(cfg.secure, "leader")
    return console.Serving(cfg.console_bind, files.cert, files.key)


def add_site_args(p) -> None:
    """The flags every site program takes: the run's (teleop/net/flags.py), then a site's own:
    --direct, the Rerun sink and the record level."""
    flags.add_run_args(p, "this site's")
    p.add_argument("--direct", action="store_true", help="no proxy: the leader listens, the follower connects")
    add_rerun_args(p, default="off")
    record.add_record_args(p)


def site_main(site: str, argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog=f"python -m {site}_site", description=f"The {site} site process.")
    add_site_args(p)
    if site == "leader":
        p.add_argument("--console-bind", default="127.0.0.1", metavar="ADDR",
                       help="the operator's console listens on this address of the machine (default 127.0.0.1; "
                            "another is served over TLS with this site's certificate)")
    a = p.parse_args(argv)
    try:
        cfg = SiteConfig(site, a.scenario, tuple(a.overrides), a.case, a.scheme, a.seed, a.duration,
                         a.run_id, tuple(a.connect) or (transport.DEFAULT_ENDPOINT,),
                         tuple(a.listen) or (transport.DEFAULT_ENDPOINT,), a.clock, a.direct, a.out, a.secure,
                         a.rerun, a.rt_priority, record.level(a.record), getattr(a, "console_bind", "127.0.0.1"))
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
    if cfg.clock == "realtime" and scheduling == "normal" and pacing.short_slice():   # the loop's thread
        scheduling = f"normal, slice {pacing.SLICE_NS / 1e6:g} ms asked"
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


