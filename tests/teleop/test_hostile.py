"""Hostile traffic on the sites' inbound keys changes nothing (issue: link supervision).

A process of its own (a Zenoh client, as an intruder on the network would be) publishes garbage
at 1 kHz on both sites' inbound keys during a lockstep run: random bytes, truncated msgpack,
wrong types, NaN and infinities, huge arrays, the wrong protocol version, another run id, and
replays of the run's own messages out of order. The run must equal the clean run bit for bit,
and the sites must count what they rejected.
"""

import json
import os
import random
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from teleop import runner, scenario, system, transport, wire
from teleop.launch import free_port, launch

TEST_B = Path(__file__).resolve().parents[2] / "scenarios" / "test_b.toml"
RUN_ID = "hostile-run"


def _garbage(rng: random.Random, sender: str, replay: list[bytes]) -> bytes:
    good = [wire.PROTOCOL_VERSION, RUN_ID, sender, 5, 5_000_000, time.time_ns(), [0.1, 0.2], [0.3, 0.4],
            5_300_000, 0, False]
    kind = rng.randrange(9)
    if kind == 0:
        return os.urandom(rng.randrange(1, 200))
    if kind == 1:
        return msgpack.packb(good)[:rng.randrange(1, 40)]
    if kind == 2:
        return msgpack.packb([*good[:3], "seven", *good[4:]])
    if kind == 3:
        return msgpack.packb([*good[:6], [float("nan"), 0.0], [float("inf"), 0.0], *good[8:]])
    if kind == 4:
        return msgpack.packb([*good[:6], [0.0] * 5000, good[7], *good[8:]])
    if kind == 5:
        return msgpack.packb([wire.PROTOCOL_VERSION + 1, *good[1:]])
    if kind == 6:
        return msgpack.packb([good[0], "another-run", *good[2:]])
    if kind == 7:
        return msgpack.packb([*good[:2], "follower" if sender == "leader" else "leader", *good[3:]])
    return replay[rng.randrange(len(replay))] if replay else os.urandom(8)


def _intruder(endpoint: str, stop: threading.Event, sent: dict, ready: threading.Event) -> None:
    keys = transport.keys(RUN_ID)
    conf = transport.make_config("client", [endpoint], (), connect_timeout_ms=20_000)
    rng = random.Random(7)
    replay: dict[str, list[bytes]] = {"leader": [], "follower": []}
    with transport.Link(conf) as link:
        seen = {site: link.subscribe(keys.delivered(site), maxlen=4096) for site in ("leader", "follower")}
        outs = {site: link.publisher(keys.delivered(site)) for site in ("leader", "follower")}
        ready.set()
        next_t = time.perf_counter()
        while not stop.is_set():
            for site, out in outs.items():
                replay[site].extend(item.payload for item in seen[site].drain())
                del replay[site][:-2000]
                # The sender of a site's inbound messages is the other site.
                out.put(_garbage(rng, "follower" if site == "leader" else "leader", replay[site]))
                sent[site] += 1
            next_t += 1e-3
            time.sleep(max(0.0, next_t - time.perf_counter()))


def test_garbage_on_the_inbound_keys_changes_nothing_and_is_counted(tmp_path):
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 8.0)
    port = free_port()
    stop, ready = threading.Event(), threading.Event()
    sent = {"leader": 0, "follower": 0}
    intruder = threading.Thread(target=_intruder, args=(f"tcp/127.0.0.1:{port}", stop, sent, ready), daemon=True)
    intruder.start()
    try:
        m = launch(rs, TEST_B, [], "lockstep", tmp_path / "run", direct=False, force=False, progress=False,
                   run_id=RUN_ID, port=port)
    finally:
        stop.set()
        intruder.join(timeout=10)
    assert ready.is_set() and min(sent.values()) > 500, sent
    ref = runner.simulate(rs)
    got = dict(np.load(tmp_path / "run" / "trajectory.npz"))
    for key, value in ref.trajectory.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)
    assert m["events"] == ref.metrics["events"]
    for site in ("leader", "follower"):
        meta = json.loads((tmp_path / "run" / site / "meta.json").read_text())
        reasons = meta["rejected_by_reason"]
        for reason in ("malformed", "version", "run_id", "nonfinite", "type", "sender"):
            assert reasons[reason] > 0, (site, reasons)
        assert reasons["oversize"] + reasons["shape"] > 0, (site, reasons)
        assert meta["stale"] > 0, (site, meta)   # the replays
        assert meta["delivered"] + meta["drop_notices"] <= rs.n_ticks
