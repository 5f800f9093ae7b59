"""A site's memory over a long run: what it keeps per tick streams to disk, and a backlog of
messages due at once is delivered whole, whatever their number."""

import tracemalloc
from pathlib import Path

import numpy as np

from teleop.config import scenario, system
from teleop.net import wire
from teleop.net.clock import RunClock
from teleop.results import sitefiles
from teleop.site.config import SiteConfig
from teleop.site.outputs import FLUSH_ROWS, Counters, Outputs, Recorder
from teleop.site import receiver as site_receiver
from teleop.site.receiver import Receiver
from teleop.site.sites import Follower

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"


def _config(tmp_path: Path, clock: str) -> SiteConfig:
    return SiteConfig("follower", SCENARIO, (), None, None, None, None, "r1", (), (), clock, False, tmp_path)


def test_each_ticks_lateness_streams_to_timing_f64_in_memory_that_does_not_grow(tmp_path):
    rs = system.spec(scenario.load(SCENARIO), None, "B", 1, 60.0)
    site, cfg = Follower(rs), _config(tmp_path, "realtime")
    outputs = Outputs(cfg, rs, site)
    n = 40 * FLUSH_ROWS + 7   # 40 s of ticks: as a list of ints, ~1.4 MB
    tracemalloc.start()
    try:
        for j in range(n):
            outputs.timing.row()[0] = j
            outputs.timing.commit()
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    outputs.close(cfg, rs, site, "completed", Counters(), wire.RejectCounter(run_id="r1", sender="leader"), {})
    assert peak < 64_000, peak
    np.testing.assert_array_equal(sitefiles.lateness_ns(tmp_path), np.arange(n, dtype=np.float64))


def test_a_lockstep_backlog_larger_than_the_inbox_is_delivered_whole(tmp_path):
    """Under FIFO a delay that falls from D to 0 releases the D / period messages sent meanwhile at
    one tick: 10 000 here, more than the 8192 rows the arrived buffer starts with."""
    rs = system.spec(scenario.load(SCENARIO, ["delay.d2=constant:10"]), None, "B", 1, 20.0)
    site, cfg = Follower(rs), _config(tmp_path, "lockstep")
    arrivals = Recorder(tmp_path / "arrivals.i64", np.empty((FLUSH_ROWS, 4), np.int64))
    receiver = Receiver(cfg, site, None, Counters(), wire.RejectCounter(run_id="r1", sender="leader"),
                              arrivals, RunClock(), 0, system.link(rs), lambda: None)
    n, period, release = 10_000, rs.period_ns, 10_000_000_000
    for k in range(n):
        m = wire.StateMessage("r1", "leader", k, k * period, 0, (float(k), 0.0), (0.0, 0.0), release_ns=release)
        receiver.accept(wire.encode(m), 0, release)
    assert receiver.deliver(release - period) == 0
    assert receiver.deliver(release) == n and receiver.counters.delivered == n
    np.testing.assert_array_equal(receiver.arrived[:n, 0], np.arange(n))
    np.testing.assert_array_equal(receiver.arrived[:n, 2], np.arange(n))   # each row its own message's


def test_copies_are_told_from_new_messages_over_a_run_longer_than_the_window(tmp_path, monkeypatch):
    monkeypatch.setattr(site_receiver, "SEEN_WINDOW", 1)   # the window the delays need, no more: a shorter test
    rs = system.spec(scenario.load(SCENARIO), None, "B", 1, 60.0)
    site, cfg = Follower(rs), _config(tmp_path, "lockstep")
    arrivals = Recorder(tmp_path / "arrivals.i64", np.empty((FLUSH_ROWS, 4), np.int64))
    receiver = Receiver(cfg, site, None, Counters(), wire.RejectCounter(run_id="r1", sender="leader"),
                              arrivals, RunClock(), 0, system.link(rs), lambda: None)
    n = 3 * receiver.seen.size
    assert n <= rs.n_ticks
    for k in range(n):
        m = wire.encode(wire.StateMessage("r1", "leader", k, k * rs.period_ns, 0, (0.0, 0.0), (0.0, 0.0),
                                          release_ns=k * rs.period_ns))
        receiver.accept(m, 0, k * rs.period_ns)
        receiver.accept(m, 0, k * rs.period_ns)   # its copy
        if k % 1000 == 0:
            receiver.deliver(k * rs.period_ns)
    assert receiver.counters.duplicated == n and receiver.last_seq == n - 1
    receiver.deliver(n * rs.period_ns)
    assert receiver.counters.delivered == n and receiver.counters.reordered == 0
    # A replay from beyond the window: not taken for new (its slot holds a later message).
    old = wire.encode(wire.StateMessage("r1", "leader", 5, 5 * rs.period_ns, 0, (0.0, 0.0), (0.0, 0.0),
                                        release_ns=5 * rs.period_ns))
    receiver.accept(old, 0, n * rs.period_ns)
    assert receiver.counters.reordered == 1 and not receiver.pending and receiver.arrivals.total == n
