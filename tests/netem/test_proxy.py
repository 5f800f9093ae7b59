"""The proxy: FIFO under fast profile changes, runtime changes apply to later messages only,
the message log matches what the site received, invalid profiles are refused."""

import csv
import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import waits
from clocks import HandClocks

from netem.proxy import Proxy
from teleop.config import scenario, system
from teleop.net import transport, wire
from teleop.net.keys import Keys

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


class _Sink:
    def __init__(self):
        self.msgs = []

    def put(self, payload):
        self.msgs.append(wire.decode(payload, run_id="r1", sender="leader"))


def _proxy(tmp_path, clock="lockstep", overrides=()):
    rs = system.spec(scenario.load(SCENARIOS / "test_b.toml", list(overrides)), "s2", "B", 1, 10.0)
    return Proxy(rs, "r1", clock, tmp_path)


class _Discard:
    def put(self, payload):
        pass


def _send(proxy, sink, seq, period_ns=1_000_000, both=False):
    """The leader's message of tick seq; both: after the follower's, as in a long run (the proxy
    judges a lockstep message's time against the other direction's, netem/proxy.py _plausible)."""
    outlets = {"d2": sink, "d1": _Discard() if both else sink}
    if both:
        back = wire.StateMessage("r1", "follower", seq, seq * period_ns, time.time_ns(), (0.0, 0.0), (0.0, 0.0))
        proxy.on_message("follower", transport.Received("k", wire.encode(back), time.time_ns()), outlets)
    msg = wire.StateMessage("r1", "leader", seq, seq * period_ns, time.time_ns(), (0.1 * seq, 0.0), (0.0, 0.0))
    proxy.on_message("leader", transport.Received("k", wire.encode(msg), time.time_ns()), outlets)


def test_fifo_under_fast_profile_changes(tmp_path):
    proxy, sink = _proxy(tmp_path), _Sink()
    specs = ["constant:0.4", "constant:0.0", "sine:mean=0.2,amp=0.1,period=1", "constant:0.35", "constant:0.01"]
    for k in range(2000):
        if k % 100 == 0:
            reply = wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2",
                                                                    "profile": specs[(k // 100) % len(specs)]})))
            assert reply["ok"], reply
        _send(proxy, sink, k)
    rel = np.array([m.release_ns for m in sink.msgs])
    assert np.all(np.diff(rel) >= 0)
    sent = np.array([m.t_ns for m in sink.msgs])
    assert np.all(rel >= sent)


def test_profile_change_applies_to_later_messages_only(tmp_path):
    proxy, sink = _proxy(tmp_path), _Sink()
    for k in range(10):
        _send(proxy, sink, k)
    before = [m.release_ns - m.t_ns for m in sink.msgs]
    proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "constant:0.1"}))
    for k in range(10, 400):
        _send(proxy, sink, k)
    after = [m.release_ns - m.t_ns for m in sink.msgs[10:]]
    assert all(abs(d - 0.1e9) > 1e6 for d in before)       # the old sine delay
    assert after[0] > 100_000_000                            # queued behind the old ones: never early
    assert after[-1] == 100_000_000                          # then the new delay
    assert [m.epoch for m in sink.msgs] == [0] * 10 + [1] * 390
    assert all(b <= a for b, a in zip([m.release_ns for m in sink.msgs], [m.release_ns for m in sink.msgs][1:]))


def test_a_message_processed_after_a_change_keeps_the_profile_it_arrived_under(tmp_path):
    # The real-time proxy takes arrivals in batches at its next release: what arrived before a
    # change is scheduled under the old profile, even when the proxy gets to it after the change.
    proxy, sink = _proxy(tmp_path), _Sink()
    arrived_before = time.time_ns()
    proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "constant:0.1"}))
    for k, recv_wall in enumerate((arrived_before, time.time_ns())):
        msg = wire.StateMessage("r1", "leader", k, k * 1_000_000, time.time_ns(), (0.0, 0.0), (0.0, 0.0))
        proxy.on_message("leader", transport.Received("k", wire.encode(msg), recv_wall), {"d2": sink, "d1": sink})
    assert [m.epoch for m in sink.msgs] == [0, 1]
    old = sink.msgs[0].release_ns
    assert old > 300_000_000                                             # the scenario's d2, not 0.1 s
    assert sink.msgs[1].release_ns == max(old, 1_000_000 + 100_000_000)  # the new one, FIFO behind it


def test_invalid_profile_is_refused_and_the_running_one_stays(tmp_path):
    proxy = _proxy(tmp_path)
    before = proxy.describe()["directions"]["d2"]["profile"]
    reply = wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "constant:-0.1"})))
    assert not reply["ok"] and "is negative" in reply["error"]
    assert proxy.describe()["directions"]["d2"]["profile"] == before
    # Beyond the bound T2: reported by the run, refused only under delay.strict.
    proxy = _proxy(tmp_path / "strict", overrides=["delay.strict=true"])
    reply = wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "constant:2"})))
    assert not reply["ok"] and "exceeds the bound T2 = 0.4 s" in reply["error"]
    reply = wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "jitter=bogus:1"})))
    assert not reply["ok"] and "unknown jitter 'bogus'" in reply["error"]


def test_message_log_matches_what_was_forwarded(tmp_path):
    proxy, sink = _proxy(tmp_path), _Sink()
    for k in range(50):
        _send(proxy, sink, k)
    proxy.close("completed")
    rows = list(csv.DictReader(open(tmp_path / "messages.csv")))
    assert [int(r["seq"]) for r in rows] == [m.seq for m in sink.msgs]
    assert [int(r["release_ns"]) for r in rows] == [m.release_ns for m in sink.msgs]
    assert all(r["dropped"] == "0" and r["direction"] == "d2" for r in rows)


def test_realtime_holds_until_release(tmp_path):
    proxy, sink = _proxy(tmp_path, "realtime", ["delay.d2=constant:0.05"]), _Sink()
    outlets = {"d2": sink, "d1": sink}
    proxy.statuses = _Statuses()
    start = time.time_ns()
    proxy.statuses.add("leader", {"kind": "start", "site": "leader", "start_wall_ns": start})
    _send(proxy, sink, 0)
    due = proxy.release_due(outlets)   # the run's start (on the proxy's run clock) + the delay
    assert sink.msgs == [] and due == proxy.start_ns + 50_000_000 and abs(proxy.start_ns - start) < 1_000_000
    waits.until(lambda: proxy.release_due(outlets) is None and sink.msgs, 2.0, "the held message's release",
                poll_s=0.002)
    proxy.close("completed")
    assert len(sink.msgs) == 1 and sink.msgs[0].release_ns == 50_000_000
    (row,) = csv.DictReader(open(tmp_path / "messages.csv"))
    assert int(row["release_wall_ns"]) == due <= int(row["forward_wall_ns"])   # held until due, not less


def test_seeded_loss_is_reproducible_matches_the_runner_and_survives_profile_changes(tmp_path):
    from netem.loss import STREAMS, loss_mask

    ov = ['link.loss_d2="ge:p=0.05,r=0.3"']
    runs = []
    for k in range(2):
        proxy, sink = _proxy(tmp_path / f"p{k}", overrides=ov), _Sink()
        for seq in range(3000):
            if seq == 1500:  # a delay change keeps the loss stream and the chain's state
                assert wire.decode_obj(proxy.control(wire.encode_obj(
                    {"op": "set", "direction": "d2", "profile": "constant:0.2"})))["ok"]
            _send(proxy, sink, seq, both=True)
        proxy.close("completed")
        runs.append(np.array([m.dropped for m in sink.msgs]))
    np.testing.assert_array_equal(runs[0], runs[1])
    rs = system.spec(scenario.load(SCENARIOS / "test_b.toml", ov), "s2", "B", 1, 10.0)
    code, params, windows = system.link(rs).loss("d2").compiled()
    expected = loss_mask(code, params, 1, STREAMS["d2"], windows, 3000, rs.period_ns)
    np.testing.assert_array_equal(runs[0], expected)
    assert 0.05 < runs[0].mean() < 0.3
    with open(tmp_path / "p0" / "messages.csv") as fh:
        logged = [int(r["dropped"]) for r in csv.DictReader(fh) if r["direction"] == "d2"]
    np.testing.assert_array_equal(np.array(logged, bool), runs[0])


def test_runtime_loss_and_dropout_change(tmp_path):
    proxy, sink = _proxy(tmp_path), _Sink()
    reply = wire.decode_obj(proxy.control(wire.encode_obj(
        {"op": "set", "direction": "d2", "profile": "loss=bernoulli:p=1;dropout=0.5:0.1"})))
    assert reply["ok"] and reply["directions"]["d2"]["loss"] == "bernoulli:p=1;dropout=0.5:0.1"
    assert reply["directions"]["d2"]["profile"].startswith("sine:")  # the delay stays as it was
    for seq in range(10):
        _send(proxy, sink, seq)
    assert all(m.dropped for m in sink.msgs)
    bad = wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "loss=ge:p=0.1"})))
    assert not bad["ok"] and "ge needs r" in bad["error"]
    assert wire.decode_obj(proxy.control(wire.encode_obj({"op": "get"})))["directions"]["d2"]["loss"].startswith("bernoulli")


def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    from netem.serve import main

    out = tmp_path / "netem"
    assert main(["--scenario", str(tmp_path / "missing.toml"), "--run-id", "r1", "--insecure", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("netem: error: ") and "missing.toml" in err and err.count("\n") == 1, err
    assert not out.exists()


class _Statuses:
    """The proxy's status inbox, filled by hand: (key, report) pairs; it never overflows."""

    def __init__(self):
        self.items = []
        self.overflows = 0

    def add(self, site, report):
        self.items.append(transport.Received(f"teleop/r1/{site}/status", wire.encode_obj(report), time.time_ns()))

    def drain(self):
        items, self.items = self.items, []
        return items


def test_a_site_that_said_done_is_acknowledged_only_once_all_it_sent_is_heard(tmp_path):
    """A site closes its session only after this acknowledgement: closing drops what is still in
    flight, and the proxy's counts must hold every message (lockstep = in-process)."""
    proxy, sink, acks = _proxy(tmp_path), _Sink(), []
    proxy.statuses = _Statuses()
    inbox, keys = transport.Inbox(8), Keys("r1")

    class _Acks:
        def put(self, payload):
            acks.append(wire.decode_obj(payload))

    for k in range(3):
        _send(proxy, sink, k)
    proxy.statuses.add("leader", {"kind": "done", "site": "leader", "sent": 5})
    proxy.statuses.add("leader", {"kind": "done", "site": "follower", "sent": 0})  # not its own: ignored
    proxy.acknowledge(inbox, keys, _Acks())
    assert acks == [] and list(proxy.owed) == ["leader"] and proxy.owed["leader"][0] == 5
    for k in range(3, 5):
        _send(proxy, sink, k)
    proxy.acknowledge(inbox, keys, _Acks())
    assert acks == [{"kind": "heard", "site": "leader", "count": 5}] and proxy.owed == {}


def test_real_time_acknowledges_a_done_at_once_and_lockstep_gives_up_after_the_grace(tmp_path, monkeypatch):
    """Real time drops rather than blocks, so a count may never be reached: its messages travel
    ahead of its done, in order. Lockstep waits for them, ACK_GRACE_S at most."""
    import netem.proxy as proxy_mod

    for clock in ("realtime", "lockstep"):
        proxy, acks = _proxy(tmp_path / clock, clock), []
        proxy.statuses = _Statuses()

        class _Acks:
            def put(self, payload):
                acks.append(wire.decode_obj(payload))

        proxy.statuses.add("follower", {"kind": "done", "site": "follower", "sent": 3})
        proxy.acknowledge(transport.Inbox(8), Keys("r1"), _Acks())
        if clock == "lockstep":
            assert acks == []
            monkeypatch.setattr(proxy_mod, "ACK_GRACE_S", -1.0)
            proxy.acknowledge(transport.Inbox(8), Keys("r1"), _Acks())
        assert acks == [{"kind": "heard", "site": "follower", "count": 0}], clock


def test_lockstep_takes_a_batch_message_by_message_and_forwards_it_as_one(tmp_path):
    from netem.serve import _take_arrivals

    proxy = _proxy(tmp_path, overrides=['link.loss_d2="bernoulli:p=0.3"'])

    class Samples:
        def __init__(self):
            self.got = []

        def put(self, payload):
            self.got.append(payload)

    samples = Samples()
    outlets = {d: transport.Batched(samples, wire.pack_batch, wire.MAX_BATCH) for d in ("d1", "d2")}
    sent = [wire.encode(wire.StateMessage("r1", "leader", k, k * 1_000_000, time.time_ns(), (0.1 * k, 0.0),
                                          (0.0, 0.0))) for k in range(40)]
    inbox = transport.Inbox(16)
    inbox.push(transport.Received("raw", wire.pack_batch(sent), time.time_ns()))
    inbox.push(transport.Received("raw", b"\xc1\x91\x01", time.time_ns()))   # a batch of an int: refused whole
    _take_arrivals(proxy, inbox, {"raw": "leader"}, outlets, 0.0)
    proxy.close("completed")
    (batch,) = samples.got                               # one sample out for the one batch in
    got = [wire.decode(p, run_id="r1", sender="leader") for p in wire.unpack_batch(batch)]
    assert [m.seq for m in got] == list(range(40))       # in order, drop notices included
    assert 0 < sum(m.dropped for m in got) < 40
    assert proxy.heard["leader"] == 41 and proxy.rejects["leader"].counts()["schema"] == 1
    rows = list(csv.DictReader(open(tmp_path / "messages.csv")))
    assert [int(r["seq"]) for r in rows] == list(range(40))
    assert {int(r["size_bytes"]) for r in rows} == {len(p) for p in sent}   # each message's own size


def test_a_lockstep_inbox_that_overflowed_fails_the_run_and_meta_json_counts_it(tmp_path):
    """A batch the full inbox dropped is lost without a drop notice: the run fails, and the count is kept."""
    from netem.serve import ProxyFailure, _lossless

    proxy = _proxy(tmp_path)
    proxy.inbox = transport.Inbox(2)
    _lossless(proxy.inbox)
    for _ in range(5):
        proxy.inbox.push(transport.Received("raw", b"", time.time_ns()))
    with pytest.raises(ProxyFailure, match=r"inbound queue overflowed \(3 of the sites' batches lost\)") as failure:
        _lossless(proxy.inbox)
    proxy.close(f"failed: {failure.value}")
    meta = json.loads((tmp_path / "meta.json").read_text())
    assert meta["outcome"] == "failed: inbound queue overflowed (3 of the sites' batches lost)"
    assert meta["inbound_overflows"] == 3 and meta["rate_limited"] == {"leader": 0, "follower": 0}


def test_realtime_release_is_fifo_and_no_wall_clock_step_moves_it(tmp_path):
    """A time-varying delay, senders whose stamps jitter by ±3 ms (tick jitter) and step, and the
    proxy's own wall clock stepped back then forward by 1 s: every message leaves in sequence
    order at the run's start + its release, none is refused, and both steps are reported."""
    from teleop.net.clock import RunClock

    c = HandClocks()
    rs = system.spec(scenario.load(SCENARIOS / "test_b.toml", ["delay.d2=sine:mean=0.1,amp=0.05,period=0.5"]),
                     "s2", "B", 1, 10.0)
    proxy, sink = Proxy(rs, "r1", "realtime", tmp_path, RunClock(c.wall_ns, c.mono_ns)), _Sink()
    proxy.statuses = _Statuses()
    proxy.statuses.add("leader", {"kind": "start", "site": "leader", "start_wall_ns": c.wall_ns()})
    outlets = {"d2": sink, "d1": _Discard()}
    rng = np.random.default_rng(3)
    start_mono = c.mono
    for k in range(3000):
        c.mono = start_mono + k * 1_000_000 + int(rng.integers(0, 500_000))
        c.step = {True: 0, k >= 1000: -1_000_000_000, k >= 2000: 1_000_000_000}[True]
        stamp = c.wall_ns() + int(rng.integers(-3_000_000, 3_000_000))   # the sender's (stepped with ours)
        msg = wire.StateMessage("r1", "leader", k, k * 1_000_000, stamp, (0.0, 0.0), (0.0, 0.0))
        proxy.on_message("leader", transport.Received("k", wire.encode(msg), c.wall_ns()), outlets)
        proxy.release_due(outlets)
        proxy.watch_clock()
    end = proxy.run_clock.now_ns()
    c.mono += 1_000_000_000
    assert proxy.release_due(outlets) is None
    proxy.close("completed")
    assert proxy.rejects["leader"].counts()["future"] == 0
    assert [m.seq for m in sink.msgs] == list(range(3000))
    rows = list(csv.DictReader(open(tmp_path / "messages.csv")))
    forward = np.array([int(r["forward_wall_ns"]) for r in rows])
    release = np.array([int(r["release_wall_ns"]) for r in rows])
    assert [int(r["seq"]) for r in rows] == list(range(3000)) and np.all(np.diff(forward) >= 0)
    np.testing.assert_array_equal(release, proxy.start_ns + np.array([int(r["release_ns"]) for r in rows]))
    due = release <= end   # (the rest left at the last look)
    assert np.all(forward >= release) and np.all(forward[due] - release[due] < 2_000_000) and due.sum() > 2800
    assert [round(s["step_s"], 3) for s in proxy.wall_steps] == [-1.0, 2.0]
    assert [round(s["t_s"]) for s in proxy.wall_steps] == [1, 2]
    assert json.loads((tmp_path / "clock.json").read_text())["wall_steps"] == proxy.wall_steps


def test_each_epoch_is_announced_before_its_messages_with_the_bound_they_keep(tmp_path):
    """Profile changes above the bound T2 and back: the proxy announces each epoch on its status
    key before the epoch's first message goes on, and every message of an epoch is released by
    max(its time, the epoch's carry) + its longest delay (what the sites judge it by)."""
    proxy, sink = _proxy(tmp_path), _Sink()
    order = []

    class _Status:
        def put(self, payload):
            order.append(("epoch", wire.decode_obj(payload)))

    class _Out(_Sink):
        def put(self, payload):
            super().put(payload)
            order.append(("state", self.msgs[-1]))

    proxy.announce_out, sink = _Status(), _Out()
    bounds = {0: (0, proxy.dirs["d2"].longest_ns)}
    for k in range(1500):
        if k in (300, 700, 1100):
            spec = {300: "constant:0.5", 700: "sine:mean=0.3,amp=0.05,period=1", 1100: "constant:0.9"}[k]
            assert wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2",
                                                                  "profile": spec})))["ok"]
        _send(proxy, sink, k, both=True)
    proxy.close("completed")
    for kind, what in order:
        if kind == "epoch":
            bounds[what["epoch"]] = (what["carry_ns"], what["longest_ns"])
        else:
            carry, longest = bounds[what.epoch]   # announced before: KeyError otherwise
            assert what.release_ns <= max(what.t_ns, carry) + longest, (what.seq, what.epoch)
    assert sorted(bounds) == [0, 1, 2, 3] and bounds[1][1] == 500_000_000 and bounds[3][1] == 900_000_000
    assert bounds[2][0] > 700_000_000 + 400_000_000   # the FIFO carries epoch 1's 0.5 s into epoch 2
    epochs = [json.loads(line) for line in (tmp_path / "epochs.jsonl").read_text().splitlines()]
    d2 = [(e["epoch"], e["from_t_ns"], e["profile"]) for e in epochs if e["direction"] == "d2"]
    assert d2[1:] == [(1, 300_000_000, "constant:0.5"), (2, 700_000_000, "sine:mean=0.3,amp=0.05,period=1,phase=0"),
                      (3, 1_100_000_000, "constant:0.9")] and d2[0][0] == 0
