"""The proxy's process (python -m netem): its loop on the open link (take what arrived, release
what is due, acknowledge, announce), `run` with its outcome, and `main`'s command line. What the
proxy does with each message is netem/proxy.py's."""

import argparse
import sys
import time
from pathlib import Path

from netem.proxy import ROUTES, Proxy
from teleop import recording
from teleop.config import scenario, system
from teleop.errors import USER_ERRORS, RunFailure, outcome_of, report_bug, started
from teleop.net import flags, pacing, process, security, transport, wire
from teleop.net.keys import Keys
from teleop.net.security import INBOUND_BURST, RATE_PER_PERIOD


LOCKSTEP_INBOX_LEN = 65536   # lockstep: the messages (batches) taken and not yet scheduled, at most


class ProxyFailure(RunFailure):
    """The proxy cannot serve the run on (a lockstep message lost to a full queue); the message says why."""


IDLE_WAIT_NS = 50_000_000   # real time, no site there: how long the loop sleeps between looks
REANNOUNCE_S = 1.0          # the newest epochs are announced again this often


def _wait_s(proxy: Proxy, outlets, most_ns: int) -> float:
    """Real time: release what is due, then how long the loop may sleep before it takes what
    arrived [s]: until the next release, at most most_ns (a period while a site is there).
    Arrivals do not wake it (they wait in their rings: transport.Polled), so an arrival is taken at
    most a period after it came. Under FIFO, with a message of its direction held, it is released
    after that one anyway; otherwise a delay shorter than the wait is served late by the rest."""
    nxt = proxy.release_due(outlets)
    now = proxy.run_clock.now_ns()
    return max(0, most_ns if nxt is None else min(most_ns, nxt - now)) * 1e-9


def _take_arrivals(proxy: Proxy, inbox, sender_of: dict[str, str], outlets, wait_s: float) -> None:
    """Everything that arrived, each scheduled in arrival order: in real time after sleeping
    wait_s, in lockstep waiting up to wait_s for the first."""
    if isinstance(inbox, transport.Polled):
        if wait_s > 0:
            time.sleep(wait_s)
        items = inbox.drain()
    else:
        first = inbox.get(timeout_s=wait_s)
        items = [] if first is None else [first, *inbox.drain()]
    for item in items:
        proxy.on_message(sender_of[item.key], item, outlets)
        for outlet in outlets.values():
            outlet.flush()


def _lossless(inbox: transport.Inbox) -> None:
    """Lockstep: ProxyFailure once the inbox has dropped a batch of the sites' (a full queue): a
    message lost without its drop notice, the run could no longer equal its in-process twin."""
    if inbox.overflows:
        raise ProxyFailure(f"inbound queue overflowed ({inbox.overflows} of the sites' batches lost)")


def _serve(proxy: Proxy, link: transport.Link, keys: Keys, clock: str) -> int:
    """The proxy's loop on an open link, until both sites have come and gone and nothing is held."""
    # Real time: per sender (one raw key each), a flood costs bounded CPU.
    rate_hz = RATE_PER_PERIOD * 1e9 / proxy.rs.period_ns if clock == "realtime" else None
    # Real time: polled at each wake-up (no callback takes the GIL per message).
    inbox = transport.Polled(INBOUND_BURST) if clock == "realtime" else transport.Inbox(LOCKSTEP_INBOX_LEN)
    proxy.inbox = inbox
    for sender in ROUTES:
        link.subscribe(keys.raw(sender), inbox=inbox, rate_hz=rate_hz, burst=INBOUND_BURST)
    proxy.statuses = link.subscribe(keys.status("leader"), maxlen=256)
    link.subscribe(keys.status("follower"), inbox=proxy.statuses)
    acks = link.publisher(keys.status("netem"), block=clock == "lockstep")
    # Real time: a site cut off must not stall the proxy (and so the other site): drop.
    block = clock == "lockstep"
    outlets = {"d2": link.publisher(keys.delivered("follower"), block),
               "d1": link.publisher(keys.delivered("leader"), block)}
    if clock == "lockstep":   # what one batch brings goes on batched (teleop/net/wire.py)
        outlets = {d: transport.Batched(o, wire.pack_batch, wire.MAX_BATCH) for d, o in outlets.items()}
    proxy.announce_out = acks
    link.serve(keys.control, proxy.control)
    presence = link.watch_alive(keys.alive_any)
    link.declare_alive(keys.alive("netem"))
    sender_of = {keys.raw("leader"): "leader", keys.raw("follower"): "follower"}
    seen: set[str] = set()
    announced_at = time.monotonic()
    while True:
        if clock == "realtime":
            there = presence.names() & ROUTES.keys()
            wait_s = _wait_s(proxy, outlets, proxy.period_ns if there else IDLE_WAIT_NS)
        else:
            wait_s = 0.05
        _take_arrivals(proxy, inbox, sender_of, outlets, wait_s)
        if clock == "lockstep":
            _lossless(inbox)
        proxy.acknowledge(inbox, keys, acks)
        proxy.watch_clock()
        if time.monotonic() - announced_at > REANNOUNCE_S:
            proxy.reannounce()
            announced_at = time.monotonic()
        names = presence.names()
        seen |= names & {"leader", "follower"}
        if seen == {"leader", "follower"} and not (names & seen) and not any(proxy.queues.values()):
            if clock == "realtime":   # what came between the last take and the sites' leaving
                _take_arrivals(proxy, inbox, sender_of, outlets, 0.0)
                if not any(proxy.queues.values()):
                    return 0
            elif len(inbox) == 0:
                return 0   # (else the sites' last messages are still to schedule, log and forward)


def run(rs: system.RunSpec, run_id: str, clock: str, listen: tuple[str, ...], out: Path,
        secure: Path | None = None, rerun: recording.RerunSink = recording.RerunSink()) -> int:
    proxy = Proxy(rs, run_id, clock, out)
    rec = recording.open_recording(rerun, run_id, out, "netem")
    proxy.rerun = recording.NetemLog(rec, clock == "realtime") if rec else None
    keys = Keys(run_id)
    tls = security.secured(secure, "netem")  # the router: TLS, and the run's access rules
    conf = transport.make_config("router", (), listen, tls=tls, access=security.access_control(keys) if tls else None)
    outcome = "failed"   # each way out below says how it ended (meta.json's outcome)
    try:
        with transport.Link(conf) as link:
            started()   # it serves on with the collector (teleop.errors.started)
            status = _serve(proxy, link, keys, clock)
        outcome = "completed"
        return status
    except BaseException as exc:
        outcome = outcome_of(exc)
        raise
    finally:
        proxy.close(outcome)
        if proxy.rerun is not None:
            proxy.rerun.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m netem", description="The netem proxy between the two sites.")
    flags.add_run_args(p, "the netem")
    recording.add_rerun_args(p, default="off")
    a = p.parse_args(argv)
    try:
        Keys(a.run_id)
        sc = scenario.load(a.scenario, a.overrides)
        rs = system.spec(sc, a.case, a.scheme, a.seed, a.duration)
        security.secured(a.secure, "netem")
        transport.check_listen(tuple(a.listen) or (transport.DEFAULT_ENDPOINT,))
        pacing.use_priority(a.rt_priority)  # before Zenoh starts its threads: they inherit it
    except USER_ERRORS as exc:
        print(f"netem: error: {exc}", file=sys.stderr)
        return 2
    security.warn_if_insecure("netem", a.insecure)
    if a.secure is not None:
        transport.log_to_stderr()  # TLS handshakes and access-control denials
    process.install_sigterm_handler()
    pacing.tighten_timer_slack()  # likewise
    if a.clock == "realtime" and a.rt_priority is None:
        pacing.short_slice()   # the loop's thread, which releases the messages
    try:
        return run(rs, a.run_id, a.clock, tuple(a.listen) or (transport.DEFAULT_ENDPOINT,), a.out, a.secure,
                   a.rerun)
    except RunFailure as exc:   # ProxyFailure, TransportError: the run could not go on
        print(f"netem: {exc}", file=sys.stderr)
        return 1
    except Exception as exc:   # a bug: its traceback beside the proxy's outputs
        return report_bug("netem", exc, a.out)
