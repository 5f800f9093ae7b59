"""The `flood` group: real time under a flood of garbage on the follower's inbound key."""

import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from teleop.apps.bench.realtime import run_launch
from teleop.apps.bench.table import fmt


FLOOD_HZ = 10_000


def _flood(endpoint: str, key: str, rate_hz: int, stop, sent: list, ready) -> None:
    """Garbage (random bytes of 1..200) on key at rate_hz, in batches each millisecond."""
    from teleop.net import transport

    with transport.Link(transport.make_config("client", [endpoint], (), connect_timeout_ms=20_000)) as link:
        out = link.publisher(key, block=False)
        ready.set()
        per_ms, rng, next_t = max(1, rate_hz // 1000), np.random.default_rng(13), time.perf_counter()
        while not stop.is_set():
            for n in rng.integers(1, 200, per_ms):
                out.put(os.urandom(int(n)))
            sent[0] += per_ms
            next_t += 1e-3
            time.sleep(max(0.0, next_t - time.perf_counter()))


def bench_flood(duration_s: float = 20.0, rate_hz: int = FLOOD_HZ) -> dict:
    """Real time under a flood of garbage at rate_hz on the follower's inbound key (an --insecure
    run, where anyone may put there; a secured run admits no one but the proxy), beside the same
    run without it: the sites' tick lateness, what the rate limit dropped, the link's safe stops."""
    import threading

    from teleop.apps.launch import free_port
    from teleop.net.keys import Keys

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for flood in (False, True):
            port, run_id = free_port(), f"flood{int(flood)}"
            stop, ready, sent = threading.Event(), threading.Event(), [0]
            flooder = threading.Thread(target=_flood, args=(f"tcp/127.0.0.1:{port}", Keys(run_id).delivered("follower"),
                                                            rate_hz, stop, sent, ready), daemon=True)
            if flood:
                flooder.start()
            try:
                m = run_launch("realtime", duration_s, Path(tmp), insecure=True, port=port, run_id=run_id)
            finally:
                stop.set()
                if flood:
                    flooder.join(timeout=10)
            meta = json.loads((Path(tmp) / f"realtime-{duration_s:g}-insecure-{run_id}" / "follower" / "meta.json")
                              .read_text())
            head = f"flood {rate_hz / 1000:g} kHz garbage on the follower's inbound key" if flood else "same run, no flood"
            for site in ("leader", "follower"):
                t = m["timing"][site]
                print(f"{head}, {site}: tick lateness {fmt(t['tick_lateness_ms'])}, overruns {t['overruns']}, "
                      f"safe stops {m['supervision'][site]['safe_stops']}")
            print(f"{head}: sent {sent[0]}, follower rate-limited {meta['rate_limited']}, rejected {meta['rejected']}, "
                  f"follower CPU {m['processes']['follower']['cpu_s']:.1f} s over {duration_s:g} s")
            rows[flood] = {"metrics": m, "meta": meta, "sent": sent[0]}
    return rows
