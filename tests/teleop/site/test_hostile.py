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
import waits

from teleop.apps.launch import free_port, launch
from teleop.config import scenario, system
from teleop.net import transport, wire
from teleop.net.keys import Keys
from teleop.runners import inprocess as runner

TEST_B = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"
RUN_ID = "hostile-run"

# A lockstep run goes ~6x faster than real time, and an intruder joins once the router listens and
# its (TLS) session is up: ~3 s into a launch here, more on a loaded host. Runs of 6 and 8 s were
# over first (CI: 1 forged message heard; no garbage sent at all). A 40 s run lasts ~6 s of the
# intruder's ~10 s here (2 800 forged messages heard).
INTRUDED_RUN_S = 40.0


def _sealed(items) -> bytes:
    """A hand-made payload with a valid checksum, as a foreign sender would write it."""
    return wire.seal(msgpack.packb(items))


def _garbage(rng: random.Random, sender: str, replay: list[bytes]) -> bytes:
    good = [wire.PROTOCOL_VERSION, RUN_ID, sender, 5, 5_000_000, time.time_ns(), [0.1, 0.2], [0.3, 0.4],
            5_300_000, 0, False, [0.0, 0.0], [0.0, 0.0], 0.0]   # ..., wave, force, energy (wire.STATE_FIELDS)
    kind = rng.randrange(10)
    if kind == 0:
        return os.urandom(rng.randrange(1, 200))  # no valid checksum
    if kind == 9:
        return wire.seal(os.urandom(rng.randrange(1, 200)))
    if kind == 1:
        return wire.seal(msgpack.packb(good)[:rng.randrange(1, 40)])
    if kind == 2:
        return _sealed([*good[:3], "seven", *good[4:]])
    if kind == 3:
        return _sealed([*good[:6], [float("nan"), 0.0], [float("inf"), 0.0], *good[8:]])
    if kind == 4:
        return _sealed([*good[:6], [0.0] * 5000, good[7], *good[8:]])
    if kind == 5:
        return _sealed([wire.PROTOCOL_VERSION + 1, *good[1:]])
    if kind == 6:
        return _sealed([good[0], "another-run", *good[2:]])
    if kind == 7:
        return _sealed([*good[:2], "follower" if sender == "leader" else "leader", *good[3:]])
    return replay[rng.randrange(len(replay))] if replay else os.urandom(8)


def _genuine(payload: bytes, sender: str) -> bool:
    """A delivered sample of this run (a batch of messages that each decode), not garbage."""
    try:
        return all(wire.decode(m, run_id=RUN_ID, sender=sender) for m in wire.unpack_batch(payload))
    except wire.WireError:
        return False


def _intruder(endpoint: str, stop: threading.Event, sent: dict, ready: threading.Event) -> None:
    keys = Keys(RUN_ID)
    waits.wait_listening(int(endpoint.rsplit(":", 1)[1]))   # see _forger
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
                # The sender of a site's inbound messages is the other site.
                sender = "follower" if site == "leader" else "leader"
                # What the key carried: the proxy's deliveries, and this session's own garbage too
                # (Zenoh gives a session what it publishes), which is no replay: only the former.
                replay[site].extend(item.payload for item in seen[site].drain() if _genuine(item.payload, sender))
                del replay[site][:-2000]
                out.put(_garbage(rng, sender, replay[site]))
                sent[site] += 1
            next_t += 1e-3
            stop.wait(max(0.0, next_t - time.perf_counter()))   # 1 kHz, and out at once when told


def test_garbage_on_the_inbound_keys_changes_nothing_and_is_counted(tmp_path):
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, INTRUDED_RUN_S)
    port = free_port()
    stop, ready = threading.Event(), threading.Event()
    sent = {"leader": 0, "follower": 0}
    intruder = threading.Thread(target=_intruder, args=(f"tcp/127.0.0.1:{port}", stop, sent, ready), daemon=True)
    intruder.start()
    try:
        m = launch(rs, TEST_B, [], "lockstep", tmp_path / "run", direct=False, force=False, progress=False,
                   run_id=RUN_ID, port=port, insecure=True)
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
        for reason in ("checksum", "malformed", "version", "run_id", "nonfinite", "type", "sender"):
            assert reasons[reason] > 0, (site, reasons)
        assert reasons["oversize"] + reasons["shape"] > 0, (site, reasons)
        assert meta["duplicated"] > 0, (site, meta)   # the replays
        assert meta["delivered"] + meta["drop_notices"] <= rs.n_ticks


def _forger(run_dir: Path, identity: str | None, make, stop: threading.Event, sent: list, ready: threading.Event) -> None:
    """A client of the run in run_dir (its link.json: endpoint, certificates), presenting the run's
    own certificate of `identity` (None: an insecure run), that puts make(i) -> [(key, payload)] at
    about 1 kHz until stopped."""
    from teleop.net.linkfile import LinkFileError, read_link
    from teleop.net.security import TlsFiles

    while True:
        try:
            info = read_link(run_dir)
            break
        except LinkFileError:
            if stop.wait(0.05):
                return
    # The link file is written before the router starts, and a client that finds no router retries
    # up to 1 s apart (transport.make_config): polling the port joins within 0.1 s of the router.
    waits.wait_listening(int(info.endpoint.rsplit(":", 1)[1]))
    tls = None if identity is None else TlsFiles.in_dir(info.certs, identity)
    conf = transport.make_config("client", [info.endpoint], (), connect_timeout_ms=20_000, tls=tls)
    with transport.Link(conf) as link:
        outs: dict[str, transport.Outlet] = {}
        ready.set()
        i = 0
        while not stop.is_set():
            for key, payload in make(i):
                if key not in outs:
                    outs[key] = link.publisher(key)
                outs[key].put(payload)
                sent[0] += 1
            i += 1
            time.sleep(1e-3)


def _future(run_id: str, sender: str, i: int, *, released: bool) -> bytes:
    """A well-formed state of `sender` from far ahead: seq 10^7 + i, or a plausible seq with a far
    time, or (delivered) a plausible time with a release far ahead: every way to lie about time."""
    seq = 10**7 + i
    kind = i % 3
    t_ns = seq * 1_000_000 if kind == 0 else (i % 50) * 1_000_000 + (10**13 if kind == 1 else 0)
    release = None if not released else t_ns + (10**13 if kind == 2 else 1_000_000)
    return wire.encode_state(run_id, sender, seq if kind != 1 else i % 50, t_ns, time.time_ns(), 1.5, -1.5, 3.0,
                             -3.0, release, 0)


def _run_with(tmp_path, rs, make, identity, **kw) -> tuple[dict, int]:
    stop, ready, sent = threading.Event(), threading.Event(), [0]
    out = tmp_path / "run"
    forger = threading.Thread(target=_forger, args=(out, identity, make, stop, sent, ready), daemon=True)
    forger.start()
    try:
        m = launch(rs, TEST_B, [], "lockstep", out, direct=False, force=False, progress=False, run_id=RUN_ID, **kw)
    finally:
        stop.set()
        forger.join(timeout=10)
    assert ready.is_set(), "the forger never joined"
    return m, sent[0]


def _same_as_in_process(tmp_path, rs, m) -> None:
    ref = runner.simulate(rs)
    got = dict(np.load(tmp_path / "run" / "trajectory.npz"))
    for key, value in ref.trajectory.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)
    assert m["events"] == ref.metrics["events"]


def test_forged_future_states_on_the_inbound_keys_are_rejected_and_change_nothing(tmp_path):
    """Insecure run (anyone may put on the delivered keys): the receivers' own test."""
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, INTRUDED_RUN_S)
    keys = Keys(RUN_ID)

    def make(i):
        return [(keys.delivered("follower"), _future(RUN_ID, "leader", i, released=True)),
                (keys.delivered("leader"), _future(RUN_ID, "follower", i, released=True))]

    m, sent = _run_with(tmp_path, rs, make, None, insecure=True)
    assert sent > 500
    _same_as_in_process(tmp_path, rs, m)
    for site in ("leader", "follower"):
        meta = json.loads((tmp_path / "run" / site / "meta.json").read_text())
        assert meta["rejected_by_reason"]["future"] > 50, (site, meta["rejected_by_reason"])
        assert meta["stale"] == 0, (site, meta)      # no genuine sample was ever judged stale


def test_a_peer_with_the_leaders_identity_cannot_poison_the_proxy(tmp_path):
    """Default (secured) run; the forger holds the leader's valid certificate and puts future
    states on the leader's own raw key, which the access rules allow: the proxy refuses them
    before scheduling, so the follower's FIFO is never held and the run is the clean one."""
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, INTRUDED_RUN_S)
    keys = Keys(RUN_ID)
    m, sent = _run_with(tmp_path, rs, lambda i: [(keys.raw("leader"), _future(RUN_ID, "leader", i, released=False))],
                        "leader")
    assert sent > 500
    _same_as_in_process(tmp_path, rs, m)
    rejected = json.loads((tmp_path / "run" / "netem" / "rejected.json").read_text())
    assert rejected["leader"]["future"] > 50, rejected
    follower = json.loads((tmp_path / "run" / "follower" / "meta.json").read_text())
    assert follower["stale"] == 0 and follower["rejected"] == 0, follower
