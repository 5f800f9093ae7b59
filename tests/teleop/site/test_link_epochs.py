"""A link changed while the run goes on, and the clocks a run judges time by.

A profile change is an epoch: the proxy announces each with the bound its messages are released
by, the sites judge a sample by its epoch's bound, and the run's report says when and by how much
a change broke Assumption 3. Within a run, time is the run clock (teleop/net/clock.py): a stepped
wall clock moves nothing. The end-to-end runs raise d2 above T2 = 0.4 s (Test B s2) for ~4 s and
back, in real time and in lockstep.
"""

import json
import threading
import time
from pathlib import Path

import host
import numpy as np
import pyarrow.parquet as pq
import pytest
import waits
from clocks import HandClocks

from netem import messagelog
from netem.proxy import Proxy
from teleop.apps.cli import main
from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.net import transport, wire
from teleop.net.clock import RunClock
from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER
from teleop.site import ports as site_ports
from teleop.site.config import SiteConfig
from teleop.site.outputs import FLUSH_ROWS, Counters, Recorder
from teleop.site.receiver import Receiver
from teleop.site.sites import Follower

TEST_B = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"
PERIOD_NS = 1_000_000


class _ToInbox:
    """An outlet into a site's inbox (batched: one message a batch, as lockstep carries them)."""

    def __init__(self, inbox: transport.Inbox, batched: bool):
        self.inbox, self.batched = inbox, batched

    def put(self, payload):
        self.inbox.push(transport.Received("k", wire.pack_batch([payload]) if self.batched else payload,
                                           time.time_ns()))


def _receiver(tmp_path: Path, clock_mode: str, rs, clock: RunClock | None = None, start_ns: int = 0):
    cfg = SiteConfig("follower", TEST_B, (), "s2", "B", 1, rs.duration_s, "r1", (), (), clock_mode, False,
                          tmp_path)
    ports = site_ports.Ports(transport.Inbox(4096), transport.Inbox(8), transport.Presence(), None, None, set(),
                        transport.Inbox(16))
    tmp_path.mkdir(parents=True, exist_ok=True)
    arrivals = Recorder(tmp_path / "arrivals.i64", np.empty((FLUSH_ROWS, 4), np.int64))
    rx = Receiver(cfg, Follower(rs), ports, Counters(), wire.RejectCounter(run_id="r1", sender="leader"),
                        arrivals, clock or RunClock(), start_ns, system.link(rs), lambda: None)
    return rx, ports


def test_a_site_judges_each_sample_by_the_bound_of_its_epoch(tmp_path):
    """The proxy's d2 raised to 0.5 s (above T2 = 0.4 s) and back: a follower that hears the
    proxy's announcements takes every sample, FIFO's carry-over into the next epoch included; one
    that judges every sample by the starting bound refuses the held ones as `future`."""
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 5.0)
    proxy = Proxy(rs, "r1", "lockstep", tmp_path / "netem")
    states, announced = [], []

    class _Keep:
        def __init__(self, into):
            self.into = into

        def put(self, payload):
            self.into.append(payload)

    proxy.announce_out = _Keep(announced)
    outlets = {"d2": _Keep(states), "d1": _Keep([])}
    n = 1500
    for k in range(n):
        if k in (300, 800):
            spec = "constant:0.5" if k == 300 else "constant:0.3"
            assert wire.decode_obj(proxy.control(wire.encode_obj({"op": "set", "direction": "d2", "profile": spec})))["ok"]
        for sender in ("follower", "leader"):
            m = wire.StateMessage("r1", sender, k, k * PERIOD_NS, time.time_ns(), (0.0, 0.0), (0.0, 0.0))
            proxy.on_message(sender, transport.Received("k", wire.encode(m), time.time_ns()), outlets)
    proxy.close("completed")
    got = {}
    for name, hears in (("hears", True), ("deaf", False)):
        rx, ports = _receiver(tmp_path / name, "lockstep", rs)
        for payload in announced if hears else []:
            _ToInbox(ports.proxy_status, batched=False).put(payload)
        for payload in states:
            _ToInbox(ports.inbox, batched=True).put(payload)
        rx.take(0, (n - 1) * PERIOD_NS)
        got[name] = (rx.rejects.counts()["future"], rx.last_seq, sorted(rx.epochs))
    assert got["hears"] == (0, n - 1, [0, 1, 2])
    held = sum(1 for p in states if (m := wire.decode(p, run_id="r1", sender="leader")).release_ns - m.t_ns > 0.401e9)
    assert held > 400 and got["deaf"][0] == held and got["deaf"][2] == [0]


def test_a_stepped_wall_clock_at_a_site_moves_no_arrival_and_refuses_nothing(tmp_path):
    """A real-time follower whose wall clock steps back, then forward, by 1 s: every sample is
    taken, and its arrivals are recorded on the run's clock, one period apart."""
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 5.0)
    c = HandClocks(7_000_000_000)
    clock = RunClock(c.wall_ns, c.mono_ns)
    rx, ports = _receiver(tmp_path, "realtime", rs, clock, clock.from_wall(c.wall_ns()))
    for j in range(300, 3000):
        c.mono += PERIOD_NS
        c.step = -1_000_000_000 if 1000 <= j < 2000 else (1_000_000_000 if j >= 2000 else 0)
        sent = j - 300
        m = wire.encode_state("r1", "leader", sent, sent * PERIOD_NS, 0, 0.0, 0.0, 0.0, 0.0, j * PERIOD_NS, 0, False,
                              0.0, 0.0, 0.0, 0.0, 0.0)
        ports.inbox.push(transport.Received("k", m, c.wall_ns()))   # stamped as the transport does: wall clock
        rx.take(j, j * PERIOD_NS)
    rx.arrivals.close()
    arrivals = np.fromfile(tmp_path / "arrivals.i64", np.int64).reshape(-1, 4)
    assert rx.rejects.counts()["future"] == 0 and rx.last_seq == 2699 and len(arrivals) == 2700
    np.testing.assert_array_equal(np.diff(arrivals[:, 2]), PERIOD_NS)


def test_the_proxy_takes_the_run_start_from_the_leader_announcement(tmp_path):
    """The real-time proxy holds a message until the run's start + its release: it must know the
    start before the first state comes (the leader announces it 300 ms ahead)."""
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 5.0)
    said = []

    class _Status:
        def put(self, payload):
            said.append(payload)

    cfg = SiteConfig("leader", TEST_B, (), "s2", "B", 1, 5.0, "r1", (), (), "realtime", False, tmp_path)
    start = site_ports.agree_start(cfg, _Status(), None)
    proxy = Proxy(rs, "r1", "realtime", tmp_path / "netem")
    proxy.statuses = transport.Inbox(8)
    proxy.statuses.push(transport.Received("teleop/r1/leader/status", said[0], time.time_ns()))
    proxy.hear_status()
    proxy.close("completed")
    assert proxy.heard_start_ns == start and abs(proxy.start_ns - start) < 1_000_000


def test_assumption3_over_epochs_says_when_and_by_how_much():
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 10.0)
    from netem import profiles

    a3 = system.assumption3_over_epochs(rs, "d2", [(0.0, 0, profiles.constant(0.3)), (2.0, 1, profiles.constant(0.5)),
                                                   (6.0, 2, profiles.constant(0.3))])
    up, down = a3["changes"]
    assert not a3["holds"] and a3["first_violation_t_s"] == 2.0 and a3["max_delay_s"] == 0.5
    assert (up["epoch"], up["from_t_s"], up["profile"], up["holds"]) == (1, 2.0, "constant:0.5", False)
    assert up["over_bound_s"] == pytest.approx(0.1) and up["jump_s"] == pytest.approx(0.2)
    assert down["over_bound_s"] == 0.0 and down["jump_s"] == pytest.approx(-0.2) and not down["holds"]   # a 0.2 s fall in a tick
    assert a3["max_rate"] == pytest.approx(0.2 / 1e-3)
    same = system.assumption3_over_epochs(rs, "d2", [(0.0, 0, profiles.constant(0.3)), (4.0, 1, profiles.constant(0.3))])
    assert same == {**system.assumption3(rs, system.link(system.spec(scenario.load(TEST_B, ["delay.d2=constant:0.3"]),
                                                                             "s2", "B", 1, 10.0)))["d2"],
                    "changes": [{**same["changes"][0], "jump_s": 0.0, "over_bound_s": 0.0}]}


def test_the_report_reads_the_epochs_the_proxy_recorded_and_names_one_it_cannot(tmp_path):
    from netem.profiles import ProfileError
    from teleop.results import assemble

    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 10.0)
    ls = system.link(rs)
    (tmp_path / "netem").mkdir()
    lines = [{"direction": "d2", "epoch": 0, "from_t_ns": 0, "profile": ls.delay("d2").spec},
             {"direction": "d1", "epoch": 0, "from_t_ns": 0, "profile": ls.delay("d1").spec},
             {"direction": "d2", "epoch": 1, "from_t_ns": 2_500_000_000, "profile": "constant:0.5"}]
    (tmp_path / "netem" / "epochs.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))
    got = assemble.epochs(tmp_path, rs, ls, "d2")
    assert [(t, e, p.spec) for t, e, p in got] == [(0.0, 0, ls.delay("d2").spec), (2.5, 1, "constant:0.5")]
    assert len(assemble.epochs(tmp_path, rs, ls, "d1")) == 1   # no change: the plain report
    with open(tmp_path / "netem" / "epochs.jsonl", "a") as fh:
        fh.write(json.dumps({"direction": "d2", "epoch": 2, "from_t_ns": 5_000_000_000,
                             "profile": f"trace:{tmp_path}/gone.tsv"}) + "\n")
    with pytest.raises(ProfileError, match="epochs.jsonl: epoch 2 of d2: .*gone.tsv"):
        assemble.epochs(tmp_path, rs, ls, "d2")


# The end-to-end runs: d2 starts a little below T2, time-varying (so that raising it to 0.5 s opens a
# silence the supervisor bridges, under stop_after = 0.25 s), goes to 0.5 s and comes back.
BASE_D2 = "sine:mean=0.35,amp=0.03,period=2"
RAISED_D2 = "constant:0.5"


def _run_with_a_raise(tmp_path: Path, clock: str, duration_s: float, raise_at_s: float, hold_s: float):
    """Launch Test B s2, raise d2 once the follower has recorded raise_at_s and set it back hold_s
    (of recorded run time) later; the metrics and the run directory."""
    ov = [f"delay.d2={BASE_D2}"]
    rs = system.spec(scenario.load(TEST_B, ov), "s2", "B", 1, duration_s)
    out = tmp_path / "run"
    result, failed = {}, []

    def run():
        try:
            result["m"] = launch(rs, TEST_B, ov, clock, out, direct=False, force=False, progress=False)
        except BaseException as exc:   # the test's own thread: say it, not lose it
            failed.append(exc)

    th = threading.Thread(target=run)
    th.start()

    def recorded():
        stage = next(tmp_path.glob(".run.partial-*"), None)
        rows = None if stage is None else stage / "follower" / "rows.f64"
        return 0.0 if rows is None else waits.recorded_s(rows, trajectory.width(PAPER, "follower"))

    try:
        for at, spec in ((raise_at_s, RAISED_D2), (raise_at_s + hold_s, BASE_D2)):
            waits.until(lambda: recorded() >= at or not th.is_alive(), 120, f"the follower recording {at} s", poll_s=0.01)
            assert th.is_alive(), failed
            assert main(["netem", "set", "--run", str(out), "--direction", "d2", spec]) == 0
    finally:
        th.join(180)
    assert not failed, failed
    return result["m"], out


def _carried_on(m: dict, out: Path, hold_s: float) -> None:
    """No sample refused, no safe stop, and the report names the raise: when, and 0.1 s above T2."""
    for site in ("leader", "follower"):
        meta = json.loads((out / site / "meta.json").read_text())
        assert meta["rejected_by_reason"]["future"] == 0 and meta["rows"] == m["duration"] * 1000, (site, meta)
    assert all(e["to"] != "safe_stop" for e in m["events"]), m["events"]
    a3 = m["link"]["d2"]["assumption3"]
    raised, back = a3["changes"]
    assert not a3["holds"] and a3["first_violation_t_s"] == raised["from_t_s"] > 0.0
    assert (raised["epoch"], raised["profile"], back["epoch"]) == (1, RAISED_D2, 2)
    assert raised["over_bound_s"] == pytest.approx(0.1) and raised["max_delay_s"] == 0.5
    assert back["over_bound_s"] == 0.0
    # When: each change from the first message the proxy scheduled under it (its log's epoch
    # column); the sets were hold_s of the follower's recorded time apart (recorded a second at a
    # time, and the leader's time leads or lags the follower's by up to a delay in lockstep).
    log = pq.read_table(out / "netem" / messagelog.PARQUET).to_pylist()
    first = {e: min(r["send_t_ns"] for r in log if r["direction"] == "d2" and r["epoch"] == e) for e in (1, 2)}
    assert (raised["from_t_s"], back["from_t_s"]) == (first[1] * 1e-9, first[2] * 1e-9)
    assert back["from_t_s"] - raised["from_t_s"] > hold_s - 1.5
    assert m["link"]["d1"]["assumption3"].get("changes") is None   # d1 never changed


def _fifo(out: Path) -> None:
    """What left the proxy left in sequence order, per direction; the sites counted nothing
    reordered, and as lost by gap exactly the messages they never got (none on a quiet host; a
    real-time publisher drops under load, and those are lost)."""
    log = pq.read_table(out / "netem" / messagelog.PARQUET).to_pylist()
    for d in ("d1", "d2"):
        # In forward order (a tie counted as an inversion):
        sent = sorted((r["forward_wall_ns"], -r["seq"]) for r in log if r["direction"] == d and r["fate"] == "delivered")
        seqs = -np.array([s for _, s in sent])
        assert len(seqs) > 7000 and int(np.sum(np.diff(seqs) < 0)) == 0, d
    for site in ("leader", "follower"):
        meta = json.loads((out / site / "meta.json").read_text())
        got = np.unique(pq.read_table(out / site / "arrivals.parquet", columns=["seq"])["seq"].to_numpy())
        never = int(got[-1]) + 1 - len(got)
        assert meta["reordered"] == 0 and meta["lost_by_gap"] == never < 20, (site, meta["lost_by_gap"], never)


def test_realtime_a_raise_above_the_bound_carries_on_is_reported_and_release_stays_fifo(tmp_path):
    """8 s in real time, d2 raised at 1.5 s for 4 s; both directions time-varying (d1 the
    scenario's sine): FIFO holds on the wall-clock release too."""
    def attempt(k):
        m, out = _run_with_a_raise(tmp_path / f"a{k}", "realtime", 8.0, 1.5, 4.0)
        _carried_on(m, out, 4.0)
        _fifo(out)

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_lockstep_a_raise_above_the_bound_carries_on_and_is_reported(tmp_path):
    m, out = _run_with_a_raise(tmp_path, "lockstep", 20.0, 2.0, 4.0)
    _carried_on(m, out, 4.0)
