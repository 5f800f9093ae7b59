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
