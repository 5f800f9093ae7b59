"""Transport over loopback: the router hub topology, liveliness, control queries, shutdown.

Every wait is an event wait with a timeout; ports are picked free per test; child processes
are killed at teardown.
"""

from __future__ import annotations

import os
import pathlib
import re
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator

import pytest

from teleop.apps.launch import free_port
from teleop.net import transport
from teleop.net.transport import (
    Inbox,
    Link,
    Outlet,
    Received,
    TransportError,
    make_config,
)
from teleop.net.keys import keys

REPO = pathlib.Path(transport.__file__).parents[2]
RUN = "t1"
K = keys(RUN)
WAIT_S = 2.0  # generous bound for events that take milliseconds


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def router(endpoint: str) -> Link:
    return Link(make_config("router", listen=[endpoint]))


def client(endpoint: str) -> Link:
    return Link(make_config("client", connect=[endpoint]))


def expect(inbox: Inbox, n: int) -> list[bytes]:
    """The first `n` payloads of `inbox`, failing if they do not all arrive in time."""
    assert inbox.wait_for(lambda: len(inbox) >= n, WAIT_S), f"{len(inbox)} of {n} payloads"
    return [item.payload for item in inbox.drain()]


def routed(out: Outlet, *inboxes: Inbox) -> None:
    """Publish probes on `out` until every inbox in `inboxes` gets one, then empty them.

    `wait_matched` holds once *one* subscriber matches; a second one declared through the router
    may still be on its way. A fence after the probes, reliable and in order, is the last of
    them: once each inbox has it, nothing of the probes is left in flight.
    """
    deadline = time.monotonic() + WAIT_S
    pending = list(inboxes)
    while pending:
        assert time.monotonic() < deadline, f"{len(pending)} of {len(inboxes)} routes never came up"
        out.put(b"probe")
        pending = [i for i in pending if not i.wait_for(lambda i=i: len(i) > 0, 0.02)]
    out.put(b"fence")
    for inbox in inboxes:
        while True:
            item = inbox.get(timeout_s=WAIT_S)
            assert item is not None, "the fence never came"
            if item.payload == b"fence":
                break


CHILD = textwrap.dedent(
    """
    import sys
    from teleop.net.keys import keys
    from teleop.net.process import install_sigterm_handler
    from teleop.net.transport import Link, make_config

    endpoint, run_id, name = sys.argv[1:]
    install_sigterm_handler()
    with Link(make_config("client", connect=[endpoint])) as link:
        inbox = link.subscribe(keys(run_id).delivered(name))
        link.declare_alive(keys(run_id).alive(name))
        if inbox.get(timeout_s=60.0) is None:  # the parent tells it when to return
            sys.exit(3)
    """
)


Spawn = Callable[[str, str], subprocess.Popen[bytes]]


@pytest.fixture
def spawn() -> Iterator[Spawn]:
    """Start a child client process `name` of run RUN on an endpoint; killed at teardown."""
    children: list[subprocess.Popen[bytes]] = []

    def start(endpoint: str, name: str) -> subprocess.Popen[bytes]:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        child = subprocess.Popen([sys.executable, "-c", CHILD, endpoint, RUN, name], cwd=REPO, env=env)
        children.append(child)
        return child

    yield start
    for child in children:
        if child.poll() is None:
            child.send_signal(signal.SIGCONT)
            child.kill()
        child.wait(timeout=5)


# --- keys and configuration --------------------------------------------------------------------


def test_keys_are_namespaced_by_run() -> None:
    k = keys("run_2-b")
    assert k.raw("leader") == "teleop/run_2-b/leader/state"
    assert k.delivered("follower") == "teleop/run_2-b/to_follower/state"
    assert k.status("netem") == "teleop/run_2-b/netem/status"
    assert k.alive("leader") == "teleop/run_2-b/alive/leader"
    assert k.alive_any == "teleop/run_2-b/alive/*"
    assert k.control == "teleop/run_2-b/netem/control"


@pytest.mark.parametrize("run_id", ["", "a/b", "a*", "x" * 65, "sp ace", "é", "$*", 7])
def test_invalid_run_ids_are_rejected(run_id: object) -> None:
    with pytest.raises(ValueError, match="run id"):
        keys(run_id)  # type: ignore[arg-type]


@pytest.mark.parametrize("name", ["", "a/b", "**", "x?"])
def test_invalid_names_in_keys_are_rejected(name: str) -> None:
    with pytest.raises(ValueError):
        K.raw(name)
    with pytest.raises(ValueError):
        K.alive(name)


def test_config_sets_scouting_off_lease_and_endpoints() -> None:
    config = make_config("client", connect=["tcp/127.0.0.1:7447"], lease_ms=1000)
    assert config.get_json("mode") == '"client"'
    assert config.get_json("scouting/multicast/enabled") == "false"
    assert config.get_json("scouting/gossip/enabled") == "false"
    assert config.get_json("transport/link/tx/lease") == "1000"
    assert config.get_json("connect/endpoints") == '["tcp/127.0.0.1:7447"]'
    assert config.get_json("listen/endpoints") == "[]"


@pytest.mark.parametrize(
    ("args", "kwargs"),
    [
        (("server",), {}),
        (("client",), {}),  # a client needs somewhere to connect
        (("client", ["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:7448"]), {}),
        (("router",), {}),  # a router needs a listen endpoint
        (("router", [], ["tcp/127.0.0.1:7447"]), {"lease_ms": 0}),
        (("router", [], ["not-an-endpoint"]), {}),
    ],
)
def test_bad_configs_are_rejected(args: tuple[object, ...], kwargs: dict[str, int]) -> None:
    with pytest.raises(ValueError):
        make_config(*args, **kwargs)  # type: ignore[arg-type]


def test_client_with_nothing_listening_fails_fast() -> None:
    start = time.monotonic()
    with pytest.raises(TransportError):
        client(free_endpoint())
    assert time.monotonic() - start < 1.0


def test_client_waits_up_to_connect_timeout_for_a_late_router() -> None:
    endpoint = free_endpoint()
    late: list[Link] = []
    timer = threading.Timer(0.3, lambda: late.append(router(endpoint)))
    timer.start()
    try:
        with Link(make_config("client", connect=[endpoint], connect_timeout_ms=3000)) as c:
            assert c.query(K.control, timeout_s=0.2) == []  # a working session
    finally:
        timer.join()
        for r in late:
            r.close()
    assert late, "the router never opened"


# --- topology: the router hub ------------------------------------------------------------------


def test_clients_of_a_router_get_each_others_publications_and_tokens() -> None:
    endpoint = free_endpoint()
    with router(endpoint), client(endpoint) as leader, client(endpoint) as follower:
        leader.declare_alive(K.alive("leader"))
        follower.declare_alive(K.alive("follower"))
        at_leader = leader.watch_alive(K.alive_any)
        at_follower = follower.watch_alive(K.alive_any)
        assert at_leader.wait_for(lambda n: n == {"leader", "follower"}, WAIT_S)
        assert at_follower.wait_for(lambda n: n == {"leader", "follower"}, WAIT_S)

        to_follower = follower.subscribe(K.raw("leader"))
        to_leader = leader.subscribe(K.raw("follower"))
        out_leader = leader.publisher(K.raw("leader"))
        out_follower = follower.publisher(K.raw("follower"))
        assert out_leader.wait_matched(WAIT_S) and out_follower.wait_matched(WAIT_S)
        for i in range(100):
            out_leader.put(b"L%d" % i)
            out_follower.put(b"F%d" % i)
        assert expect(to_follower, 100) == [b"L%d" % i for i in range(100)]  # reliable, in order
        assert expect(to_leader, 100) == [b"F%d" % i for i in range(100)]


def test_router_session_routes_and_also_subscribes_and_publishes() -> None:
    """The proxy pattern: leader -> raw -> router's own subscriber; router publishes delivered."""
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as leader, client(endpoint) as follower:
        hub_in = hub.subscribe(K.raw("leader"))
        hub.subscribe(K.raw("follower"), inbox=hub_in)  # one inbox for both directions
        to_follower = hub.publisher(K.delivered("follower"))
        follower_in = follower.subscribe(K.delivered("follower"))
        leader_out = leader.publisher(K.raw("leader"))
        follower_out = follower.publisher(K.raw("follower"))
        follower_sees_raw = follower.subscribe(K.raw("leader"))  # routed too, untouched by hub
        routed(leader_out, hub_in, follower_sees_raw)
        routed(follower_out, hub_in)
        routed(to_follower, follower_in)

        for i in range(20):
            leader_out.put(b"%d" % i)
        follower_out.put(b"from follower")
        assert hub_in.wait_for(lambda: len(hub_in) == 21, WAIT_S)
        arrivals = hub_in.drain()
        assert [r.payload for r in arrivals if r.key == K.raw("follower")] == [b"from follower"]
        for item in arrivals:
            if item.key == K.raw("leader"):
                to_follower.put(b"via-hub:" + item.payload)
        assert expect(follower_in, 20) == [b"via-hub:%d" % i for i in range(20)]
        assert expect(follower_sees_raw, 20) == [b"%d" % i for i in range(20)]


def test_unconnected_peers_with_scouting_off_do_not_find_each_other() -> None:
    a_ep, b_ep = free_endpoint(), free_endpoint()
    with Link(make_config("peer", listen=[a_ep])) as a, \
            Link(make_config("peer", listen=[b_ep])) as b, \
            Link(make_config("peer", connect=[a_ep])) as a_friend:
        isolated = b.subscribe(f"{K.root}/**")
        control = a_friend.subscribe(f"{K.root}/**")
        b.declare_alive(K.alive("b"))
        seen_by_a = a.watch_alive(K.alive_any)
        out = a.publisher(K.raw("leader"))
        assert out.wait_matched(WAIT_S)
        for _ in range(50):
            out.put(b"x")
        expect(control, 50)  # the connected peer got everything...
        assert len(isolated) == 0  # ...in that time the unconnected one got nothing
        assert "b" not in seen_by_a.names()


# --- liveliness and failure detection ----------------------------------------------------------


def test_killed_client_token_disappears_within_a_second(spawn: Spawn) -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as other:
        at_hub = hub.watch_alive(K.alive_any)
        at_other = other.watch_alive(K.alive_any)
        child = spawn(endpoint, "follower")
        assert at_hub.wait_alive("follower", 5.0)  # includes interpreter start-up
        assert at_other.wait_alive("follower", WAIT_S)
        start = time.monotonic()
        child.kill()
        assert at_hub.wait_gone("follower", 1.0)
        assert at_other.wait_gone("follower", 1.0)
        assert time.monotonic() - start < 1.0


def test_hung_client_is_declared_gone_after_the_short_lease(spawn: Spawn) -> None:
    """SIGSTOP keeps the socket open: only the 1 s lease (default 10 s) can notice it."""
    endpoint = free_endpoint()
    events: list[tuple[str, bool]] = []
    with router(endpoint) as hub:
        presence = hub.watch_alive(K.alive_any, lambda n, alive, _: events.append((n, alive)))
        child = spawn(endpoint, "leader")
        assert presence.wait_alive("leader", 5.0)
        start = time.monotonic()
        child.send_signal(signal.SIGSTOP)
        assert presence.wait_gone("leader", 2.0)
        assert 0.3 < time.monotonic() - start < 1.5
    assert events == [("leader", True), ("leader", False)]


def test_sigterm_unwinds_the_session_and_the_process_exits(spawn: Spawn) -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub:
        presence = hub.watch_alive(K.alive_any)
        child = spawn(endpoint, "leader")
        assert presence.wait_alive("leader", 5.0)
        child.terminate()
        assert child.wait(timeout=3.0) == 128 + signal.SIGTERM
        assert presence.wait_gone("leader", 1.0)


def test_process_with_a_callback_subscriber_exits_after_its_link_closes(spawn: Spawn) -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub:
        presence = hub.watch_alive(K.alive_any)
        child = spawn(endpoint, "follower")
        assert presence.wait_alive("follower", 5.0)
        out = hub.publisher(K.delivered("follower"))
        assert out.wait_matched(WAIT_S)
        out.put(b"return now")
        assert child.wait(timeout=3.0) == 0


# --- control plane -----------------------------------------------------------------------------


def test_query_reaches_a_queryable_across_the_router() -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as site:
        hub.serve(K.control, lambda request: b"ack:" + request)
        assert site.query(K.control, b"set T1=0.5", timeout_s=WAIT_S) == [b"ack:set T1=0.5"]
        assert hub.query(K.control, b"local", timeout_s=WAIT_S) == [b"ack:local"]
        assert site.query(K.status("nobody"), b"", timeout_s=0.2) == []


def test_failing_query_handler_gives_the_querier_an_error() -> None:
    endpoint = free_endpoint()

    def handler(request: bytes) -> bytes:
        raise ValueError("bad profile")

    with router(endpoint) as hub, client(endpoint) as site:
        hub.serve(K.control, handler)
        with pytest.raises(TransportError, match="ValueError: bad profile"):
            site.query(K.control, b"x", timeout_s=WAIT_S)


# --- inbox -------------------------------------------------------------------------------------


def test_inbox_keeps_the_newest_and_counts_overflows() -> None:
    inbox = Inbox(maxlen=3)
    for i in range(5):
        inbox.push(Received("k", b"%d" % i, i))
    assert (inbox.received, inbox.overflows, len(inbox)) == (5, 2, 3)
    assert [r.payload for r in inbox.drain()] == [b"2", b"3", b"4"]
    assert inbox.get() is None


def test_inbox_get_wakes_on_arrival_and_times_out() -> None:
    inbox = Inbox(maxlen=4)
    assert inbox.get(timeout_s=0.05) is None
    threading.Timer(0.05, inbox.push, [Received("k", b"late", 1)]).start()
    item = inbox.get(timeout_s=WAIT_S)
    assert item is not None and item.payload == b"late"


def test_subscriber_overflow_is_counted_and_arrival_time_stamped() -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as site:
        inbox = site.subscribe(K.delivered("leader"), maxlen=10)
        out = hub.publisher(K.delivered("leader"))
        assert out.wait_matched(WAIT_S)
        before = time.time_ns()
        for i in range(50):
            out.put(b"%d" % i)
        assert inbox.wait_for(lambda: inbox.received == 50, WAIT_S)
        items = inbox.drain()
        assert [r.payload for r in items] == [b"%d" % i for i in range(40, 50)]
        assert inbox.overflows == 40
        assert all(before <= r.recv_wall_ns <= time.time_ns() for r in items)


def _drained(inbox: transport.Polled, n: int) -> list[Received]:
    """What a polled inbox holds once n payloads have come (drained as a loop does, repeatedly)."""
    items: list[Received] = []
    deadline = time.monotonic() + WAIT_S
    while len(items) + inbox.limited < n and time.monotonic() < deadline:
        items += inbox.drain()
        time.sleep(0.001)
    return items


def test_a_polled_inbox_takes_each_key_in_order_stamped_when_taken() -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as site:
        inbox = hub.subscribe(K.raw("leader"), inbox=transport.Polled(64))
        assert hub.subscribe(K.raw("follower"), inbox=inbox) is inbox
        witness = hub.subscribe(f"{K.root}/*/state")   # stamped as each sample reaches the hub
        outs = {name: site.publisher(K.raw(name)) for name in ("leader", "follower")}
        assert all(out.wait_matched(WAIT_S) for out in outs.values())
        for i in range(20):
            for out in outs.values():
                out.put(b"%d" % i)
        assert witness.wait_for(lambda: witness.received == 40, WAIT_S), witness.received   # all arrived
        before = time.time_ns()
        assert all(r.recv_wall_ns < before for r in witness.drain())
        items = _drained(inbox, 40)
        for name in ("leader", "follower"):
            assert [r.payload for r in items if r.key == K.raw(name)] == [b"%d" % i for i in range(20)]
        assert inbox.received == 40 and inbox.drain() == []
        assert all(r.recv_wall_ns >= before for r in items)   # the time it was taken, not the arrival's


def test_a_polled_inbox_keeps_the_newest_of_a_full_ring_and_limits_as_it_takes() -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as sender:
        ring = hub.subscribe(K.delivered("leader"), inbox=transport.Polled(10))
        limited = hub.subscribe(K.delivered("follower"), inbox=transport.Polled(4096), rate_hz=500.0, burst=20)
        witness = hub.subscribe(f"{K.root}/*/state", maxlen=4096)   # counts what reached the hub
        outs = [sender.publisher(K.delivered(name)) for name in ("leader", "follower")]
        assert all(out.wait_matched(WAIT_S) for out in outs)
        for i in range(50):
            outs[0].put(b"%d" % i)
        for _ in range(2000):
            outs[1].put(b"x")
        assert witness.wait_for(lambda: witness.received == 2050, WAIT_S), witness.received   # all in the rings
        assert [r.payload for r in ring.drain()] == [b"%d" % i for i in range(40, 50)]
        items = _drained(limited, 2000)
        assert len(items) + limited.limited == 2000 and len(items) == limited.received
        assert limited.limited > 1000, (len(items), limited.limited)   # taken at once: the burst, not 2000


def test_only_transport_imports_zenoh() -> None:
    pattern = re.compile(r"^\s*(import|from)\s+zenoh\b", re.MULTILINE)
    sources = [p for pkg in ("teleop", "leader_site", "follower_site", "netem")
               for p in (REPO / pkg).rglob("*.py")]
    assert [p.name for p in sources if pattern.search(p.read_text())] == ["transport.py"]


def test_rate_limit_admits_bursts_then_the_rate_and_counts_the_rest() -> None:
    from teleop.net.transport import RateLimit

    now = [0]

    def admit_at(t_ns: int) -> bool:
        now[0] = t_ns
        return limit.admit()

    limit = RateLimit(rate_hz=1000.0, burst=50, clock=lambda: now[0])
    assert sum(admit_at(0) for _ in range(5000)) == 50     # back to back: the burst
    assert limit.limited == 5000 - 50
    # Then one per millisecond: 10 offered every 250 us for 100 ms, 100 admitted.
    assert sum(admit_at(k * 250_000) for k in range(1, 401) for _ in range(10)) == 100
    assert sum(admit_at(10**9) for _ in range(200)) == 50   # quiet for 0.9 s: refilled, to the burst at most
    assert limit.limited == 5000 - 50 + 4000 - 100 + 150
    with pytest.raises(ValueError):
        RateLimit(0.0, 10)


def test_a_flooded_subscription_drops_beyond_its_rate_uncopied() -> None:
    endpoint = free_endpoint()
    with router(endpoint) as hub, client(endpoint) as sender:
        inbox = hub.subscribe(K.delivered("follower"), rate_hz=500.0, burst=20)
        out = sender.publisher(K.delivered("follower"))
        assert out.wait_matched(WAIT_S)
        for _ in range(2000):
            out.put(b"x")
        deadline = time.monotonic() + 10.0
        while inbox.received + inbox.limited < 2000 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert inbox.received + inbox.limited == 2000
        assert inbox.limited > 1000 and inbox.received < 1000, (inbox.received, inbox.limited)


def test_batched_holds_until_flushed_or_full_then_puts_one_sample() -> None:
    class Sent:
        def __init__(self) -> None:
            self.samples: list[bytes] = []

        def put(self, payload: bytes) -> None:
            self.samples.append(payload)

    sent = Sent()
    out = transport.Batched(sent, b"|".join, most=3)   # type: ignore[arg-type]
    out.put(b"a")
    out.put(b"b")
    assert sent.samples == []          # held
    out.flush()
    out.flush()                        # nothing held: nothing sent
    for p in (b"c", b"d", b"e", b"f"):
        out.put(p)
    assert sent.samples == [b"a|b", b"c|d|e"]   # full at 3: put at once
    out.flush()
    assert sent.samples == [b"a|b", b"c|d|e", b"f"]
