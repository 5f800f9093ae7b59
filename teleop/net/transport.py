"""Zenoh transport of the co-simulation: the one module that speaks Zenoh.

One cohesive thing, over ~400 lines for that reason: the session configuration, the link, its
inboxes, publishers and presence all wrap the one Zenoh API, and no other module imports zenoh.

Topology: the netem proxy is the hub. It opens a ROUTER-mode session listening on an endpoint
(DEFAULT_ENDPOINT) and both sites connect to it as CLIENTS, so every sample physically crosses
the proxy process. In direct mode (no proxy) the leader is the router and the follower its
client. Scouting is off everywhere: a process talks only to the endpoints it is given.

Secured (`make_config(..., tls=TlsFiles, access=security.access_control(...))`, teleop/net/security.py):
TLS only, each process presenting its own certificate, the router admitting only the
run's authority and filtering every message by the sender's certificate name (see
`access_control`). `log_to_stderr` puts Zenoh's record of handshakes and denials on stderr.

Payloads are opaque bytes here (teleop.net.wire encodes them). Zenoh runs subscriber, liveliness and
queryable callbacks on its own threads; they only copy bytes into thread-safe structures
(`Inbox`, `Presence`) that the owning thread reads, and never call Zenoh. The proxy's real-time
inbox (`Polled`) has no callback: Zenoh queues its samples in rings that the loop drains.

Shutdown: a session with a callback subscriber that is never closed hangs the interpreter at exit
(zenoh-python#434), so a `Link` must be used as a context manager, and a process calls
`teleop.net.process.install_sigterm_handler()` so that SIGTERM unwinds its `with` blocks.
"""

from __future__ import annotations

import collections
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Sequence
from types import TracebackType
from typing import Literal, NamedTuple, get_args

import zenoh

from teleop.errors import RunFailure, UserError
from teleop.net import process
from teleop.net.security import TlsFiles, secure_endpoint

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
DEFAULT_LEASE_MS = 1000  # a hung process is declared dead after ~0.75 lease
DEFAULT_INBOX_LEN = 1024
Mode = Literal["client", "peer", "router"]
MODES: tuple[Mode, ...] = get_args(Mode)

_log = logging.getLogger(__name__)


class TransportError(RunFailure):
    """A Zenoh operation failed (cannot open, bad endpoint, failed query)."""


# What a secured process logs of Zenoh (RUST_LOG, if set, replaces it): warnings and errors;
# every TLS handshake accepted (with the peer's certificate name) or refused (with the reason);
# "Msg intercepted!" for every message the access rules drop (Zenoh gives no
# detail at that level, and its detailed decisions are logged only alongside every *allowed*
# message, thousands a second); and "did not match any configured ACL subject" for an identity
# that has no rights at all.
SECURE_LOG = ("warn,zenoh_link_tls=debug,zenoh::net::routing::interceptor=trace,"
              "zenoh::net::routing::interceptor::access_control=info")


def log_to_stderr(directives: str = SECURE_LOG) -> None:
    """Turn Zenoh's own log on, uncoloured, on this process's stderr (once per process).

    The binding writes it to file descriptor 1, so fd 1 is pointed at stderr: call this only in
    a process that prints nothing of its own on stdout (the proxy, the sites).
    """
    os.environ.setdefault("NO_COLOR", "1")
    process.stdout_to_stderr()
    zenoh.init_log_from_env_or(directives)


def make_config(
    mode: Mode,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    *,
    lease_ms: int = DEFAULT_LEASE_MS,
    connect_timeout_ms: int = 0,
    tls: TlsFiles | None = None,
    access: dict | None = None,
) -> zenoh.Config:
    """A Zenoh configuration with explicit endpoints only.

    mode: "router" (the proxy, or the leader in direct mode) needs `listen`; "client" (a site)
    needs `connect` and no `listen`. lease_ms: transport lease [ms] this process declares; if it
    stops responding, the others drop it after about 0.75 lease (a killed process at once: its
    socket closes), so every process of a run uses the same short lease. connect_timeout_ms: how long the first connection is retried before `Link` raises
    (0: one attempt; -1: forever). After a loss a client reconnects by itself (a
    router restarting: its subscriptions and tokens re-declared).
    tls: secure the session as the identity of these files: TLS only (tcp endpoints become tls,
    see secure_endpoint), this identity's certificate presented on every link, peers verified
    against the authority and, on connect, against the endpoint's host name; a link closes when
    a certificate expires. access: the router's access rules (access_control); required for a
    secured router, and only for one.
    """
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {MODES}")
    if mode == "client" and (not connect or listen):
        raise ValueError("a client needs connect endpoints and no listen endpoints")
    if mode == "router" and not listen:
        raise ValueError("a router needs listen endpoints")
    if lease_ms <= 0:
        raise ValueError(f"lease_ms={lease_ms} must be > 0")
    if access is not None and (tls is None or mode != "router"):
        raise ValueError("access rules are for a secured router (authenticated by certificate) only")
    if tls is not None and mode == "router" and access is None:
        raise ValueError("a secured router needs access rules (security.access_control)")
    if tls is not None:
        connect = [secure_endpoint(e) for e in connect]
        listen = [secure_endpoint(e) for e in listen]
    settings = {
        "mode": mode,
        "connect/endpoints": list(connect),
        "listen/endpoints": list(listen),
        "scouting/multicast/enabled": False,
        "scouting/gossip/enabled": False,
        "scouting/delay": 0,  # nothing to scout: skip the 500 ms wait in open()
        "transport/link/tx/lease": lease_ms,
        "connect/timeout_ms": connect_timeout_ms,
        "connect/exit_on_failure": True,
        # Retry 0.1, 0.2, 0.4 ... 1 s apart (default 1 s): a site starting just before the proxy
        # connects within ~0.1 s of it.
        "connect/retry": {
            "period_init_ms": 100,
            "period_max_ms": 1000,
            "period_increase_factor": 2,
        },
        # Payloads are far below the shared-memory threshold, and the sites may not share /dev/shm.
        "transport/shared_memory/enabled": False,
    }
    if tls is not None:
        tls.check()
        settings |= {
            "transport/link/protocols": ["tls"],  # refuse plain tcp (and every other protocol)
            "transport/link/tls/root_ca_certificate": str(tls.ca),
            "transport/link/tls/enable_mtls": True,
            "transport/link/tls/listen_certificate": str(tls.cert),
            "transport/link/tls/listen_private_key": str(tls.key),
            "transport/link/tls/connect_certificate": str(tls.cert),
            "transport/link/tls/connect_private_key": str(tls.key),
            "transport/link/tls/verify_name_on_connect": True,
            "transport/link/tls/close_link_on_expiration": True,
        }
    if access is not None:
        settings["access_control"] = access
    config = zenoh.Config()
    for key, value in settings.items():
        try:
            config.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:  # unknown key or bad value: a bug here, or an endpoint typo
            raise UserError(f"zenoh config {key}={value!r}: {exc}") from None
    return config


def check_listen(endpoints: Sequence[str]) -> None:
    """UserError naming the first tcp/tls endpoint whose address cannot be bound (a port in use,
    an address not of this host), before a router tries and fails less clearly."""
    for endpoint in endpoints:
        proto, _, address = endpoint.partition("/")
        host, sep, port = address.rpartition(":")
        if proto not in ("tcp", "tls") or not sep or not port.isdigit():
            continue
        family = socket.AF_INET6 if host.startswith("[") else socket.AF_INET
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind((host.strip("[]"), int(port)))
            except OSError as exc:
                raise UserError(f"--listen {endpoint}: cannot listen there ({exc.strerror})") from None


class Received(NamedTuple):
    """A payload as it arrived: the subscription `key` that got it, its bytes, and the local
    wall clock at arrival (time.time_ns()) [ns]. (A tuple: built once per message.)"""

    key: str
    payload: bytes
    recv_wall_ns: int


class RateLimit:
    """Token bucket of one subscription: at most `rate_hz` payloads per second on average, `burst`
    at once (the bucket is full after a quiet spell). What exceeds it is counted in `limited` and
    dropped before it is copied or decoded, so a flood on a key costs its receiver a bounded share
    of CPU. Called by one thread only: the Zenoh thread of an Inbox's callback, or the loop that
    drains a Polled inbox. `clock`: monotonic nanoseconds (a test's own clock)."""

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], int] = time.monotonic_ns) -> None:
        if not rate_hz > 0 or burst < 1:
            raise ValueError(f"rate_hz={rate_hz} must be > 0 and burst={burst} >= 1")
        self.per_token_ns = 1e9 / rate_hz
        self.burst = float(burst)
        self.tokens = float(burst)
        self.clock = clock
        self.last_ns = clock()
        self.limited = 0

    def admit(self) -> bool:
        now = self.clock()
        self.tokens = min(self.burst, self.tokens + (now - self.last_ns) / self.per_token_ns)
        self.last_ns = now
        if self.tokens >= 1.0:
            self.tokens -= 1.0
            return True
        self.limited += 1
        return False


class _Receiving:
    """What every inbox holds and counts: its bound `maxlen`, the payloads `received`, and
    `limits`, the rate limits of the subscriptions feeding it, by key (Link.subscribe's rate_hz)."""

    def __init__(self, maxlen: int) -> None:
        if maxlen <= 0:
            raise ValueError(f"maxlen={maxlen} must be > 0")
        self.maxlen = maxlen
        self.received = 0
        self.limits: dict[str, RateLimit] = {}

    @property
    def limited(self) -> int:
        """Payloads dropped by the rate limits (every subscription feeding this inbox)."""
        return sum(r.limited for r in self.limits.values())


class Inbox(_Receiving):
    """Bounded FIFO of received payloads, filled by a Zenoh thread, read by one consumer.

    When full, the oldest item is dropped and counted in `overflows`; `limited`: the rate limits'
    drops (_Receiving).
    """

    def __init__(self, maxlen: int) -> None:
        super().__init__(maxlen)
        self._items: collections.deque[Received] = collections.deque(maxlen=maxlen)
        self._cond = threading.Condition()
        self.overflows = 0

    def push(self, item: Received) -> None:
        """Append `item` and wake waiters (called on the Zenoh callback thread)."""
        with self._cond:
            if len(self._items) == self._items.maxlen:
                self.overflows += 1
            self._items.append(item)
            self.received += 1
            self._cond.notify_all()

    def get(self, timeout_s: float = 0.0) -> Received | None:
        """The oldest item, waiting up to `timeout_s` [s] for one; None if none came."""
        with self._cond:
            if self._items or self._cond.wait_for(lambda: bool(self._items), timeout_s):
                return self._items.popleft()
            return None

    def drain(self) -> list[Received]:
        """Every queued item, oldest first, without waiting."""
        with self._cond:
            items = list(self._items)
            self._items.clear()
            return items

    def wait_for(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Wait up to `timeout_s` [s] until `predicate()` holds; it is evaluated with the inbox
        lock held, now and after every arrival. Returns the last value of the predicate."""
        with self._cond:
            return self._cond.wait_for(predicate, timeout_s)

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)


class Polled(_Receiving):
    """The inbox of a real-time loop that takes what arrived at each of its wake-ups (the proxy's):
    Zenoh's receive thread queues each sample in a ring of `maxlen` per subscription, in Rust,
    without Python; `drain` takes them all. No Zenoh thread takes the GIL per message, and the
    loop is not woken by arrivals, so its CPU per message is the drain's alone. A full ring drops its oldest sample, uncounted (an Inbox counts its overflows);
    under a flood the rate limit's drops (`limited`) are counted as samples are taken.

    What `drain` returns is stamped with the time each sample was taken (`Received.recv_wall_ns`),
    not the time it reached this process. The sites keep an Inbox for that reason: their arrival
    times are the delays the receiver measures, which draining at each tick would round up to the
    tick.
    Rate limits (Link.subscribe's rate_hz) are applied as samples are taken: what exceeds them is
    dropped before it is copied or decoded."""

    def __init__(self, maxlen: int) -> None:
        super().__init__(maxlen)
        self._sources: list[tuple[str, zenoh.Subscriber, RateLimit | None]] = []

    def add(self, key: str, subscriber: zenoh.Subscriber, limit: RateLimit | None) -> None:
        self._sources.append((key, subscriber, limit))

    def drain(self) -> list[Received]:
        """What is queued, each subscription's in arrival order (the subscriptions one after the
        other), without waiting: at most `maxlen` samples of each per call, so that a flood
        faster than the loop can take it never keeps the loop from its other work (what is left
        waits for the next call, or is pushed out of its ring)."""
        items: list[Received] = []
        put = zenoh.SampleKind.PUT
        for key, subscriber, limit in self._sources:
            for _ in range(self.maxlen):
                sample = subscriber.try_recv()
                if sample is None:
                    break
                if sample.kind == put and (limit is None or limit.admit()):
                    items.append(Received(key, sample.payload.to_bytes(), time.time_ns()))
        self.received += len(items)
        return items


AliveCallback = Callable[[str, bool, int], None]


class Presence:
    """Set of live process names (the last chunk of each liveliness token's key).

    `on_change(name, alive, wall_ns)` runs on a Zenoh thread at every change, before waiters
    wake; keep it short and do not call Zenoh from it.
    """

    def __init__(self, on_change: AliveCallback | None = None) -> None:
        self._names: set[str] = set()
        self._cond = threading.Condition()
        self._on_change = on_change

    def update(self, name: str, alive: bool) -> None:
        """Record that `name` became alive or gone (called on the Zenoh liveliness thread)."""
        with self._cond:
            if alive:
                self._names.add(name)
            else:
                self._names.discard(name)
            if self._on_change is not None:  # under the lock: waiters wake after it has run
                self._on_change(name, alive, time.time_ns())
            self._cond.notify_all()

    def names(self) -> frozenset[str]:
        """Names alive now."""
        with self._cond:
            return frozenset(self._names)

    def wait_for(self, predicate: Callable[[frozenset[str]], bool], timeout_s: float) -> bool:
        """Wait up to `timeout_s` [s] until `predicate(names)` holds; returns its last value."""
        with self._cond:
            return self._cond.wait_for(lambda: predicate(frozenset(self._names)), timeout_s)

    def wait_alive(self, name: str, timeout_s: float) -> bool:
        """Wait up to `timeout_s` [s] until `name` is alive."""
        return self.wait_for(lambda names: name in names, timeout_s)

    def wait_gone(self, name: str, timeout_s: float) -> bool:
        """Wait up to `timeout_s` [s] until `name` is not alive."""
        return self.wait_for(lambda names: name not in names, timeout_s)


class Outlet:
    """Publisher of payloads on one key: reliable, real-time priority. Two kinds:
    - block=True, for throughput (lockstep): a put waits under back-pressure (never drops), and
      Zenoh may batch samples into one write (fewer writes per tick than express);
    - block=False, for latency (real time): express (sent at once, not batched), and a full queue
      drops the sample: a peer cut off the network must not stall the loop (a blocking publisher
      would wait on the dark link, and the loop's other peer would then wait on it)."""

    def __init__(self, session: zenoh.Session, key: str, block: bool = True) -> None:
        self._publisher = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
            priority=zenoh.Priority.REAL_TIME,
            express=not block,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._matched = False
        self._cond = threading.Condition()
        # The listener also reports the current status once it is known (zenoh 1.10).
        self._listener = self._publisher.declare_matching_listener(self._on_matching)

    def _on_matching(self, status: zenoh.MatchingStatus) -> None:
        with self._cond:
            self._matched = status.matching
            self._cond.notify_all()

    def put(self, payload: bytes) -> None:
        """Publish `payload`."""
        self._publisher.put(payload)

    def flush(self) -> None:
        """Nothing is held here (Batched holds): a no-op."""

    def wait_matched(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` [s] until a subscriber matches the key."""
        with self._cond:
            return self._cond.wait_for(lambda: self._matched, timeout_s)


class Batched:
    """An outlet that holds what is put and publishes it as one sample, `pack(payloads)`, when
    flushed or once `most` are held (lockstep: teleop.net.wire's batches). Nothing is sent until
    then: the owner flushes before it waits for anything its peers send back."""

    def __init__(self, outlet: Outlet, pack: Callable[[list[bytes]], bytes], most: int) -> None:
        self._outlet, self._pack, self._most = outlet, pack, most
        self._held: list[bytes] = []

    def put(self, payload: bytes) -> None:
        """Hold `payload`; publish what is held once `most` are."""
        self._held.append(payload)
        if len(self._held) >= self._most:
            self.flush()

    def flush(self) -> None:
        """Publish what is held, as one sample (nothing if nothing is held)."""
        if self._held:
            self._outlet.put(self._pack(self._held))
            self._held = []


class Link:
    """One Zenoh session and the entities a process declares on it; a context manager.

    Everything declared through the link lives until `close()` (idempotent, run on `with` exit).
    """

    def __init__(self, config: zenoh.Config) -> None:
        try:
            self._session = zenoh.open(config)
        except zenoh.ZError as exc:
            raise TransportError(f"cannot open zenoh session: {exc}") from None
        self._entities: list[object] = []  # keeps declarations alive until close

    def __enter__(self) -> Link:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def close(self) -> None:
        """Undeclare everything and close the session."""
        self._entities.clear()
        self._session.close()

    def publisher(self, key: str, block: bool = True) -> Outlet:
        """A publisher on `key` (see Outlet)."""
        outlet = Outlet(self._session, key, block)
        self._entities.append(outlet)
        return outlet

    def subscribe(
        self, key: str, *, inbox: Inbox | Polled | None = None, maxlen: int = DEFAULT_INBOX_LEN,
        rate_hz: float | None = None, burst: int = DEFAULT_INBOX_LEN,
    ) -> Inbox | Polled:
        """An inbox receiving every payload put on `key` (a key expression, wildcards allowed).

        Pass the `inbox` of another subscription to wait on several keys at once (the proxy's
        two directions); `Received.key` tells them apart. Otherwise a new Inbox of `maxlen`. A
        Polled inbox is filled by polling (a ring of its maxlen for this key) instead of callbacks.
        rate_hz: admit at most this many payloads per second on this key (bursts of `burst`),
        dropping the rest uncopied (RateLimit); None: no limit.
        """
        target = Inbox(maxlen) if inbox is None else inbox
        limit = None if rate_hz is None else target.limits.setdefault(key, RateLimit(rate_hz, burst))
        if isinstance(target, Polled):
            subscriber = self._session.declare_subscriber(key, zenoh.handlers.RingChannel(target.maxlen))
            self._entities.append(subscriber)
            target.add(key, subscriber, limit)
            return target

        def on_sample(sample: zenoh.Sample) -> None:
            process.pin_thread_state()   # this Zenoh thread keeps its Python thread state
            if sample.kind == zenoh.SampleKind.PUT and (limit is None or limit.admit()):
                target.push(Received(key, sample.payload.to_bytes(), time.time_ns()))

        self._entities.append(self._session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False)))
        return target

    def declare_alive(self, key: str) -> None:
        """Declare a liveliness token on `key` (e.g. Keys.alive(name)) until the link closes."""
        self._entities.append(self._session.liveliness().declare_token(key))

    def watch_alive(self, key: str, on_change: AliveCallback | None = None) -> Presence:
        """Track the liveliness tokens matching `key` (e.g. Keys.alive_any), present ones too."""
        presence = Presence(on_change)

        def on_sample(sample: zenoh.Sample) -> None:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            presence.update(name, sample.kind == zenoh.SampleKind.PUT)

        subscriber = self._session.liveliness().declare_subscriber(key, on_sample, history=True)
        self._entities.append(subscriber)
        return presence

    def serve(self, key: str, handler: Callable[[bytes], bytes]) -> None:
        """Answer queries on `key` with `handler(request payload)` (run on a Zenoh thread).

        If the handler raises, the querier receives an error reply naming the exception.
        """

        def on_query(query: zenoh.Query) -> None:
            request = b"" if query.payload is None else query.payload.to_bytes()
            try:
                reply = handler(request)
            except Exception as exc:  # the querier must hear of it; the handler thread goes on
                _log.exception("query handler on %s failed", key)
                query.reply_err(f"{type(exc).__name__}: {exc}".encode())
            else:
                query.reply(key, reply)

        self._entities.append(self._session.declare_queryable(key, on_query))

    def query(self, key: str, payload: bytes = b"", timeout_s: float = 1.0) -> list[bytes]:
        """Query `key`; the payloads of the replies received within `timeout_s` [s].

        Raises TransportError if a queryable replied with an error.
        """
        replies = self._session.get(key, payload=payload, timeout=timeout_s)
        payloads = []
        for reply in replies:
            if reply.ok is None:
                raise TransportError(f"query {key} failed: {reply.err.payload.to_string()}")
            payloads.append(reply.ok.payload.to_bytes())
        return payloads
