"""`make bench`'s rows, run short where they run processes: the flood row (the sites keep their
timing under a 10 kHz flood of garbage on the follower's inbound key, and the rate limit is what
absorbs it), the targets table, the round trip, the tick profile and the floor."""

import host
import pytest

from teleop.apps import bench




@pytest.mark.slow
def test_flood_row(capsys):
    def attempt(k):
        rows = bench.bench_flood(duration_s=4.0)
        out = capsys.readouterr().out
        assert "flood 10 kHz garbage on the follower's inbound key, follower: tick lateness" in out
        assert "same run, no flood, leader: tick lateness" in out
        flood, clean = rows[True], rows[False]
        assert flood["sent"] > 20_000, flood["sent"]          # ~10 kHz over the run
        # a host too slow to take the flood at the limiter's rate sees none limited: real time
        assert flood["meta"]["rate_limited"] > 0 and clean["meta"]["rate_limited"] == 0, (flood["meta"], clean["meta"])
        assert flood["meta"]["outcome"] == "completed"
        # Bounded cost: the follower's CPU under the flood stays within a small multiple of the clean run's.
        cpu = {k: r["metrics"]["processes"]["follower"]["cpu_s"] for k, r in rows.items()}
        assert cpu[True] < 3 * cpu[False] + 2.0, cpu

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_sweep_row_runs_test_c_in_a_process_of_its_own(capsys, monkeypatch):
    monkeypatch.setattr(bench, "RESULTS", [])
    bench.bench_sweep(1, seeds=1, duration_s=0.2)
    out = capsys.readouterr().out
    assert "Test C sweep, 21 runs of 0.2 s on 1 workers:" in out, out
    assert bench.RESULTS[0][0] == "Test C, 21 runs of 0.2 s on 1 workers"


def test_the_targets_table_says_met_or_missed(capsys, monkeypatch):
    monkeypatch.setattr(bench, "RESULTS", [])
    bench._target("in-process 100 s", 0.123, 0.20, "s", ".3f")
    bench._target("lockstep 100 s", 12.5, 10.0, "s", ".1f")
    bench.print_targets()
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "targets:"
    assert lines[2].split() == ["in-process", "100", "s", "0.123", "s", "<=", "0.200", "s", "met"]
    assert lines[3].split()[-1] == "MISSED"


def test_the_round_trip_row_runs_plain_and_secured(tmp_path):
    from teleop.net import certs

    certs.create(tmp_path, ("netem", "leader", "follower"))
    for certdir in (None, tmp_path):
        median, p99 = bench._round_trip_us(certdir, n=50, warm=10)
        assert 0 < median <= p99 < 1e6


def test_the_tick_profile_parts_measure_something():
    from teleop.apps import tickprofile

    assert 0 < tickprofile.exchange_call_us() < 1e4
    enc, dec = tickprofile.wire_us()
    assert 0 < enc < 1e3 and 0 < dec < 1e3


@pytest.mark.slow
def test_the_tick_profile_splits_each_process_by_thread():
    from teleop.apps import tickprofile

    usage = tickprofile.thread_cpu(duration_s=8.0, window_s=2.0)
    assert set(usage) == set(tickprofile.PROGRAMS)
    for threads in usage.values():
        assert "site or proxy loop (Python)" in threads and any(t.startswith(("rx", "tx")) for t in threads), threads
        assert all(u >= 0 and s >= 0 for u, s in threads.values())


@pytest.mark.slow
def test_the_floor_relays_the_clients_states_in_each_arrangement():
    from teleop.apps import zenohfloor

    def attempt(k):
        for arrangement in zenohfloor.ARRANGEMENTS:
            f = zenohfloor.floor(arrangement, duration_s=1.0)
            assert set(f) == {"router", "leader", "follower"}
            # 1000 a client in the common window, 2000 through the router (a starved host loses some)
            assert all(n > 800 for _, n, _ in f.values()) and f["router"][1] > 1600, (arrangement, f)
            assert all(0 < cpu < 1e4 and 0 < put < 1e4 for cpu, _, put in f.values()), (arrangement, f)

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py
