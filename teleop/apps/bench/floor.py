"""The `floor` group (`python -m teleop.apps.bench --only floor`): what the real-time topology costs
before any of our work.

Three processes exchange state messages at the exchange rate as the networked run does, and do
nothing else: two clients (the sites) each publish one message per period and drain what came,
and a router (the proxy) drains both raw keys once per period and republishes each message on the
other client's key at once. The transport is ours (teleop.net.transport: the same sessions,
express publishers, inboxes), over plain TCP on loopback; no physics, no decoding, no delay, no
log. The three start at one wall-clock instant (the parent sends it once all are connected) and
report their CPU per period over the same window, after a second of warm-up.

Three arrangements of the inboxes:
- callback: every inbox an Inbox (a Zenoh thread enters Python per message);
- proxy polled: the router's a transport.Polled, the clients' an Inbox (the product's);
- all polled: every inbox a Polled (a lower bound; the sites keep callbacks, transport.Polled says why).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time

from teleop.net import pacing, transport, wire
from teleop.net.keys import Keys
from teleop.net.security import INBOUND_BURST

ARRANGEMENTS = {"callback": (False, False), "proxy polled": (True, False), "all polled": (True, True)}
PERIOD_NS = 1_000_000
WARM_S = 1.0
TAIL_S = 0.5
START_AFTER_S = 0.2   # the common start, after the last process said ready
RUN_ID = "floor"


def _cpu_s() -> float:
    t = os.times()
    return t.user + t.system


def _inbox(polled: bool) -> transport.Inbox | transport.Polled:
    return transport.Polled(INBOUND_BURST) if polled else transport.Inbox(INBOUND_BURST)   # the product's bounds


def _serve(role: str, endpoint: str, polled: bool, duration_s: float) -> None:
    """One process of the floor: the router relays, a client sends and drains; prints
    `CPU_US_PER_PERIOD RELAYED_OR_RECEIVED PUT_CPU_US` over the window."""
    keys = Keys(RUN_ID)
    router = role == "router"
    conf = (transport.make_config("router", (), (endpoint,)) if router
            else transport.make_config("client", (endpoint,), ()))
    pacing.tighten_timer_slack()
    with transport.Link(conf) as link:
        if router:
            inbox = link.subscribe(keys.raw("leader"), inbox=_inbox(polled))
            link.subscribe(keys.raw("follower"), inbox=inbox)
            to = {keys.raw("leader"): link.publisher(keys.delivered("follower"), block=False),
                  keys.raw("follower"): link.publisher(keys.delivered("leader"), block=False)}
        else:
            inbox = link.subscribe(keys.delivered(role), inbox=_inbox(polled))
            out = link.publisher(keys.raw(role), block=False)
            payload = wire.encode_state(RUN_ID, role, 0, 0, time.time_ns(), 0.1, 0.2, 0.3, 0.4, None, 0, False,
                                        0.0, 0.0, 0.0, 0.0, 0.0)
        print("ready", flush=True)
        start_wall_ns = int(sys.stdin.readline())   # the common start, from the parent
        start = time.perf_counter_ns() + (start_wall_ns - time.time_ns())
        # The window: after WARM_S; the router goes on for TAIL_S after it, relaying the clients'
        # last messages.
        warm = int(WARM_S * 1e9 // PERIOD_NS)
        n_periods = int((WARM_S + duration_s) * 1e9 // PERIOD_NS)
        n_loop = n_periods + (int(TAIL_S * 1e9 // PERIOD_NS) if router else 0)
        clock = time.thread_time_ns
        got = puts = put_ns = 0   # in the window: messages relayed or received, puts, their CPU [ns]
        cpu0 = cpu = 0.0
        for j in range(n_loop):
            if j == warm:
                cpu0 = _cpu_s()
            counted = warm <= j < n_periods
            pacing.pace(start + j * PERIOD_NS)
            if router:
                for item in inbox.drain():
                    c0 = clock()
                    to[item.key].put(item.payload)
                    if counted:
                        puts += 1
                        put_ns += clock() - c0
            else:
                c0 = clock()
                out.put(payload)
                c1 = clock()
                n = len(inbox.drain())
                if counted:
                    got += n
                    puts += 1
                    put_ns += c1 - c0
            if j == n_periods - 1:
                cpu = _cpu_s() - cpu0
        if router:
            got = puts   # what it relayed: one put each
    print(f"{1e6 * cpu / (n_periods - warm):.1f} {got} {put_ns / max(1, puts) / 1e3:.1f}", flush=True)


def _ready(proc: subprocess.Popen, role: str) -> None:
    if proc.stdout.readline().strip() != "ready":
        raise RuntimeError(f"floor: the {role} did not start (exit {proc.wait(timeout=10)})")


def floor(arrangement: str, duration_s: float) -> dict[str, tuple[float, int, float]]:
    """Run the three processes under `arrangement` (ARRANGEMENTS); per role, (µs of CPU per
    period, messages relayed or received, µs of CPU per put: the calling thread's)."""
    from teleop.apps.launch import free_port

    router_polled, clients_polled = ARRANGEMENTS[arrangement]
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    roles = {"router": router_polled, "leader": clients_polled, "follower": clients_polled}
    procs = {}
    try:
        for role, polled in roles.items():
            procs[role] = subprocess.Popen([sys.executable, "-m", "teleop.apps.bench.floor", role, endpoint,
                                            str(int(polled)), str(duration_s)], stdin=subprocess.PIPE,
                                           stdout=subprocess.PIPE, text=True)
            if role == "router":   # listening before the clients connect
                _ready(procs[role], role)
        for role in ("leader", "follower"):
            _ready(procs[role], role)
        start_wall_ns = time.time_ns() + int(START_AFTER_S * 1e9)
        for proc in procs.values():
            proc.stdin.write(f"{start_wall_ns}\n")
            proc.stdin.flush()
        out = {}
        for role, proc in procs.items():
            fields = proc.communicate(timeout=duration_s + 60)[0].split()
            if proc.returncode != 0 or len(fields) < 3:
                raise RuntimeError(f"floor: the {role} failed (exit {proc.returncode})")
            out[role] = (float(fields[-3]), int(fields[-2]), float(fields[-1]))
        return out
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()


def bench_floor(duration_s: float = 5.0) -> None:
    for arrangement in ARRANGEMENTS:
        f = floor(arrangement, duration_s)
        total = sum(cpu for cpu, _, _ in f.values())
        print(f"floor, {arrangement}: the router {f['router'][0]:.0f}, the clients {f['leader'][0]:.0f} and "
              f"{f['follower'][0]:.0f} us of CPU per 1 ms period, together {total:.0f} us = {total / 1e3:.2f} core; "
              f"a put {f['router'][2]:.1f} us of the router's thread, {f['leader'][2]:.1f} of a client's "
              f"(relayed {f['router'][1]}, received {f['leader'][1]} + {f['follower'][1]} in {duration_s:g} s; "
              "1 kHz states through a Python router, plain TCP, nothing else)")


if __name__ == "__main__":
    _serve(sys.argv[1], sys.argv[2], sys.argv[3] == "1", float(sys.argv[4]))
