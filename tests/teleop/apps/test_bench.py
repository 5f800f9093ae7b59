"""`make bench`'s rows, the bench run as the program `make bench` runs (`python -m teleop.apps.bench
--only GROUP`), short where its groups run processes, its printed rows read back: the flood row (the
sites keep their timing under a 10 kHz flood of garbage on the follower's inbound key, and the rate
limit is what absorbs it), the targets table, the round trip, the tick profile and the floor."""

import os
import re
import subprocess
import sys
from pathlib import Path

import host
import pytest

ROOT = Path(__file__).resolve().parents[3]
NUMBER = r"([-+]?\d+(?:\.\d+)?)"


def bench(*args: str, timeout_s: float = 600.0) -> str:
    """The bench's stdout for these options; an AssertionError (with its stderr) if it fails, so
    that host.retried counts a real-time run it could not finish as a failed attempt."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    done = subprocess.run([sys.executable, "-m", "teleop.apps.bench", *args], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=timeout_s)
    assert done.returncode == 0, f"bench {' '.join(args)} exited {done.returncode}:\n{done.stderr[-3000:]}"
    return done.stdout


def row(out: str, head: str, pattern: str) -> tuple[float, ...]:
    """The numbers of the printed line that starts with head, read by pattern (NUMBER for each)."""
    lines = [line for line in out.splitlines() if line.startswith(head)]
    assert lines, f"no row {head!r} in:\n{out}"
    found = re.search(pattern.replace("{n}", NUMBER), lines[0])
    assert found, f"row {lines[0]!r} does not read as {pattern!r}"
    return tuple(float(g) for g in found.groups())


@pytest.mark.slow
def test_flood_row():
    def attempt(k):
        # The bench exits 0 only if every site ended its run "completed" (launch raises otherwise).
        out = bench("--only", "flood", "--flood-duration", "4")
        assert "flood 10 kHz garbage on the follower's inbound key, follower: tick lateness" in out
        assert "same run, no flood, leader: tick lateness" in out
        counts = r": sent {n}, follower rate-limited {n}, rejected {n}, follower CPU {n} s over 4 s"
        sent, limited, _, cpu_flood = row(out, "flood 10 kHz garbage on the follower's inbound key: sent", counts)
        _, limited_clean, _, cpu_clean = row(out, "same run, no flood: sent", counts)
        assert sent > 20_000, sent          # ~10 kHz over the run
        # a host too slow to take the flood at the limiter's rate sees none limited: real time
        assert limited > 0 and limited_clean == 0, (limited, limited_clean)
        # Bounded cost: the follower's CPU under the flood stays within a small multiple of the clean run's.
        assert cpu_flood < 3 * cpu_clean + 2.0, (cpu_flood, cpu_clean)

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_the_sweep_row_runs_test_c_in_a_process_of_its_own_and_the_targets_table_says_met_or_missed():
    out = bench("--only", "sweep", "--jobs", "1", "--sweep-seeds", "1", "--sweep-duration", "0.2")
    (wall,) = row(out, "Test C sweep, 21 runs of 0.2 s on 1 workers:", r": {n} s wall \(target <= 12 s;")
    lines = out.splitlines()
    table = lines[lines.index("targets:") + 1:]
    assert len(table) == 2, table
    # The host's row is a reference: its target "-" and no verdict.
    assert table[0].split()[-1] == "-" and table[0].lstrip().startswith("host: a lone paced loop"), table[0]
    figure, got, target, verdict = re.fullmatch(r"  (.+?)  +(\S+ s)  +(<= \S+ s)  (\w+)", table[1]).groups()
    assert (figure, got, target) == ("Test C, 21 runs of 0.2 s on 1 workers", f"{wall:.1f} s", "<= 12.0 s")
    assert verdict == ("met" if wall <= 12.0 else "MISSED"), table[1]


@pytest.mark.slow
def test_the_tls_group_runs_plain_and_secured_and_the_round_trip():
    def attempt(k):
        out = bench("--only", "tls", "--tls-duration", "2", "--tls-pairs", "1")
        for site in ("leader", "follower"):
            assert f"realtime 2 s x 1, plain -> TLS, {site}: tick lateness p99" in out, out
        plain50, tls50, _, plain99, tls99, _ = row(
            out, "round trip site -> router -> site, plain -> TLS:",
            r"median {n} -> {n} us \({n}\), p99 {n} -> {n} us \({n}\)")
        assert 0 < plain50 <= plain99 < 1e6 and 0 < tls50 <= tls99 < 1e6, out

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


@pytest.mark.slow
def test_the_tick_profile_measures_each_part_and_splits_each_process_by_thread():
    out = bench("--only", "tick", "--repeat", "1", "--tick-duration", "8", "--tick-window", "2")
    kernel, call, enc, dec = row(out, "tick profile, in-process:",
                                 r"the compiled run {n} us per exchange tick .* from Python {n} us; "
                                 r"a state message: encode {n} us, decode {n} us")
    assert 0 < kernel < 1e4 and 0 < call < 1e4 and 0 < enc < 1e3 and 0 < dec < 1e3, out
    for program in ("netem", "leader_site", "follower_site"):
        line = next((x for x in out.splitlines() if x.startswith(f"tick profile, real time, {program}:")), None)
        assert line is not None, out
        parts = line.split("per tick: ", 1)[1]   # the five busiest threads: "name total (sys s)", total = user + sys
        threads = {t: (int(total), int(sys_))
                   for t, total, sys_ in re.findall(r"(?:^|, )([^,:]+?) (-?\d+) \(sys (-?\d+)\)", parts)}
        assert "site or proxy loop (Python)" in threads and any(t.startswith(("rx", "tx")) for t in threads), line
        assert all(total >= sys_ >= 0 for total, sys_ in threads.values()), line


@pytest.mark.slow
def test_the_floor_relays_the_clients_states_in_each_arrangement():
    def attempt(k):
        out = bench("--only", "floor", "--floor-duration", "1")
        for arrangement in ("callback", "proxy polled", "all polled"):
            router, leader, follower, put_router, put_client, relayed, got_l, got_f = row(
                out, f"floor, {arrangement}:",
                r"the router {n}, the clients {n} and {n} us of CPU per 1 ms period.*a put {n} us of the router's "
                r"thread, {n} of a client's \(relayed {n}, received {n} \+ {n} in 1 s;")
            # 1000 a client in the common window, 2000 through the router (a starved host loses some)
            assert got_l > 800 and got_f > 800 and relayed > 1600, (arrangement, out)
            assert all(0 < x < 1e4 for x in (router, leader, follower, put_router, put_client)), (arrangement, out)

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


@pytest.mark.slow
def test_the_operator_group_compares_the_leader_with_and_without_a_real_page_on_the_console():
    def attempt(k):
        out = bench("--only", "operator", "--operator-duration", "4", "--operator-pairs", "1")
        late0, late1, _, cpu0, cpu1, _ = row(
            out, "operator, realtime 4 s x 1, without -> with the console and a headless chromium page (nice 19), leader:",
            r"tick lateness p99 {n} -> {n} ms \({n} %.*CPU {n} -> {n} core \({n},")
        assert 0 < late0 < 1e4 and 0 < late1 < 1e4 and 0 < cpu0 < 2 and 0 < cpu1 < 2, out
        late2, cpu2, p99_2 = row(out, "operator, realtime 4 s, the page's browser at nice 0 (reference), leader:",
                                 r"tick lateness p99 {n} ms, CPU {n} core; input latency p99 {n} ms")
        assert 0 < late2 < 1e4 and 0 < cpu2 < 2 and 0 < p99_2 < 1e4, out
        p50, p99, worst, n = row(out, "operator, input latency", r"p50 {n} / p99 {n} / max {n} ms over {n} inputs")
        assert 0 < p50 <= p99 <= worst and n > 100, out   # an input a frame, a page drawing for seconds
        hz, lowest, seconds = row(out, "operator, the page's redraw rate:", r"p50 {n} Hz, lowest second {n} Hz over {n} s")
        assert 0 < lowest <= hz and seconds >= 1, out
        assert "operator: input latency p99, page to tick" in out.split("targets:")[1]

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py
