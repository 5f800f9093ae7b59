"""A site's endpoints on the link: joining it (subscribe, publish, declare alive, wait for the
others), agreeing the common start, watching the peers' presence, and saying done so that nothing
still in flight is lost when the session closes."""

import time
from dataclasses import dataclass

from teleop.net import security, transport, wire
from teleop.net.keys import Keys
from teleop.net.security import RATE_PER_PERIOD, STATUS_RATE_HZ
from teleop.site.config import SiteConfig, SiteFailure
from teleop.site.outputs import Events
from teleop.site.sites import Site

START_LEAD_NS = 300_000_000   # realtime: the common start is announced this far ahead
WAIT_REMOTE_S = 10.0          # lockstep: longest wait for a remote tick (or a peer's done) before giving up
CONNECT_TIMEOUT_MS = 10_000   # how long a site retries its first connection to the router
GONE_AFTER_NS = 10_000_000    # realtime: a peer missing this long (not having said done) is gone
INBOX_LEN = security.INBOUND_BURST   # inbound samples queued at most (> the longest lookahead: 1150 ticks at s6)


def _inbound_key(cfg: SiteConfig, keys: Keys, other: str) -> str:
    return keys.raw(other) if cfg.direct else keys.delivered(cfg.site)



@dataclass
class Ports:
    """The site's endpoints on its link: what it receives, publishes and watches."""

    inbox: transport.Inbox
    peer_status: transport.Inbox
    presence: transport.Presence
    outlet: transport.Outlet
    status: transport.Outlet
    needed: set
    proxy_status: transport.Inbox | None   # the proxy's epochs and acknowledgements (None: direct, no proxy)


def session_config(cfg: SiteConfig, keys: Keys):
    router = cfg.direct and cfg.site == "leader"
    tls = security.secured(cfg.secure, cfg.site)
    return transport.make_config("router" if router else "client", () if router else cfg.connect,
                                 cfg.listen if router else (), connect_timeout_ms=CONNECT_TIMEOUT_MS, tls=tls,
                                 access=security.access_control(keys, hub="leader") if tls and router else None)


def join(cfg: SiteConfig, link: transport.Link, keys: Keys, site: Site, events: Events) -> Ports:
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
    return Ports(inbox, peer_status, presence, outlet, status, needed, proxy_status)



class Liveness:
    """Whether the peers are there, as the supervisor sees it. In lockstep their liveliness does not
    drive virtual time (a dead peer stops the run in Receiver.take); in real time a peer gone
    before saying done is lost."""

    def __init__(self, ports: Ports, realtime: bool):
        self.ports, self.realtime = ports, realtime
        self.peer_done = False
        self.present_ns = 0
        self.reports = None   # reports(obj): the peer's reports of kind "truth" (the leader's live operator)

    def alive(self, t_ns: int) -> bool:
        if not self.realtime:
            return True
        ports = self.ports
        self.peer_done = _said_done(ports.peer_status, self.reports) or self.peer_done
        if self.peer_done or ports.needed <= ports.presence.names():
            self.present_ns = t_ns
        # Gone = absent for GONE_AFTER_NS and without a goodbye: the goodbye and the token's end
        # travel on different threads, so allow them a moment to agree.
        return t_ns - self.present_ns < GONE_AFTER_NS



def overflows(ports: Ports) -> dict[str, int]:
    """What each of the site's bounded inboxes dropped when full (the oldest first): its peer's
    states (in lockstep the run fails at the first), its peer's and the proxy's status reports."""
    return {"inbound": ports.inbox.overflows, "peer_status": ports.peer_status.overflows,
            "proxy_status": 0 if ports.proxy_status is None else ports.proxy_status.overflows}


def say_done(cfg: SiteConfig, site: Site, ports: Ports, sent: int) -> None:
    """Tell the peer and the proxy, with the count of messages sent; close only once the proxy has
    heard them all (or is gone): closing a session drops what is still in flight (the last
    states would never reach the proxy, whose counts would then differ from the in-process run's).
    In lockstep, also wait until the peer is done too (or gone): a site may finish up to a delay
    ahead, and the peer still needs what it sends (a closed session would never send its last
    states)."""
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


def _said_done(peer_status, reports=None) -> bool:
    """Whether the peer's status reports, drained, hold its done; each of kind "truth" goes to
    reports(obj) as well, if given."""
    done = False
    for item in peer_status.drain():
        try:
            obj = wire.decode_obj(item.payload)
        except wire.WireError:
            continue
        kind = obj.get("kind")
        done = done or kind == "done"
        if kind == "truth" and reports is not None:
            reports(obj)
    return done



def agree_start(cfg: SiteConfig, status: transport.Outlet, starts) -> int:
    """The common start (wall ns): the leader announces it on its status key, the follower waits for it."""
    if cfg.site == "leader":
        start = time.time_ns() + START_LEAD_NS
        for _ in range(3):
            status.put(wire.encode_obj({"kind": "start", "site": "leader", "start_wall_ns": start}))
            time.sleep(0.02)
        return start
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        item = starts.get(timeout_s=0.5)
        if item is None:
            continue
        try:
            obj = wire.decode_obj(item.payload)
        except wire.WireError:
            continue
        if obj.get("kind") == "start" and isinstance(obj.get("start_wall_ns"), int):
            return obj["start_wall_ns"]
    raise SiteFailure("the leader never announced the start")



