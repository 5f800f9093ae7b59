"""The proxy: FIFO under fast profile changes, runtime changes apply to later messages only,
the message log matches what the site received, invalid profiles are refused."""

import csv
import threading
import time
from pathlib import Path

import numpy as np

from netem.proxy import Proxy
from teleop import scenario, system, transport, wire

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"


class _Sink:
    def __init__(self):
        self.msgs = []

    def put(self, payload):
        self.msgs.append(wire.decode(payload, run_id="r1", sender="leader"))


def _proxy(tmp_path, clock="lockstep", overrides=()):
    rs = system.spec(scenario.load(SCENARIOS / "test_b.toml", list(overrides)), "s2", "B", 1, 10.0)
    return Proxy(rs, "r1", clock, tmp_path)


def _send(proxy, sink, seq, period_ns=1_000_000):
    msg = wire.StateMessage("r1", "leader", seq, seq * period_ns, time.time_ns(), (0.1 * seq, 0.0), (0.0, 0.0))
    proxy.on_message("leader", transport.Received("k", wire.encode(msg), time.time_ns()), {"d2": sink, "d1": sink})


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
    reply = wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": "constant:2"})))
    assert not reply["ok"] and "exceeds the bound T2 = 0.4 s" in reply["error"]
    assert proxy.describe()["directions"]["d2"]["profile"] == before


def test_message_log_matches_what_was_forwarded(tmp_path):
    proxy, sink = _proxy(tmp_path), _Sink()
    for k in range(50):
        _send(proxy, sink, k)
    proxy.close()
    rows = list(csv.DictReader(open(tmp_path / "messages.csv")))
    assert [int(r["seq"]) for r in rows] == [m.seq for m in sink.msgs]
    assert [int(r["release_ns"]) for r in rows] == [m.release_ns for m in sink.msgs]
    assert all(r["dropped"] == "0" and r["direction"] == "d2" for r in rows)


def test_realtime_holds_until_release(tmp_path):
    proxy, sink = _proxy(tmp_path, "realtime", ["delay.d2=constant:0.05"]), _Sink()
    _send(proxy, sink, 0)
    assert sink.msgs == [] and proxy.release_due({"d2": sink, "d1": sink}) is not None
    time.sleep(0.06)
    proxy.release_due({"d2": sink, "d1": sink})
    assert len(sink.msgs) == 1 and sink.msgs[0].release_ns == 50_000_000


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
            _send(proxy, sink, seq)
        proxy.close()
        runs.append(np.array([m.dropped for m in sink.msgs]))
    np.testing.assert_array_equal(runs[0], runs[1])
    rs = system.spec(scenario.load(SCENARIOS / "test_b.toml", ov), "s2", "B", 1, 10.0)
    code, params, windows = system.link(rs).loss("d2").compiled()
    expected = loss_mask(code, params, 1, STREAMS["d2"], windows, 3000, rs.period_ns)
    np.testing.assert_array_equal(runs[0], expected)
    assert 0.05 < runs[0].mean() < 0.3
    with open(tmp_path / "p0" / "messages.csv") as fh:
        logged = [int(r["dropped"]) for r in csv.DictReader(fh)]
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
