"""The `tick` group (`python -m teleop.apps.bench --only tick`): where a tick's microseconds go
(docs/performance.md).

- The compiled in-process run per exchange tick (both sites), and a site's exchange called once
  from Python, as a networked site calls it (the compiled tick plus Numba's argument dispatch).
- A state message's encode and decode (teleop/net/wire.py).
- Each networked process's CPU per tick by thread, user and system time (/proc/PID/task/*/stat),
  over the middle of a real-time launch of Test B s2: the site loop (the Python thread) against
  Zenoh's threads (rx-*, tx-*, app-*, acc-*).
"""

import os
import re
import statistics
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np

from teleop.apps.bench.table import TEST_B
from teleop.config import scenario, system
from teleop.results import trajectory
from teleop.runners import inprocess as runner
from teleop.site import outputs

PROGRAMS = ("netem", "leader_site", "follower_site")


def median_s(fn, repeat: int = 5, n: int = 1) -> float:
    """The time of one call of fn [s]: the median over repeat batches of n calls of their mean
    (the bench's timings; n > 1 for calls of microseconds)."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(n):
            fn()
        times.append((time.perf_counter_ns() - t0) / n * 1e-9)
    return statistics.median(times)


def kernel_per_tick(repeat: int) -> float:
    """µs per exchange tick of the compiled in-process run (both sites), median of repeat."""
    rs = system.spec(scenario.load(TEST_B), "s2", "B")
    runner.simulate(system.spec(scenario.load(TEST_B), "s2", "B", duration_s=0.1))
    kernel = runner.run_kernel(rs.laws)
    times = []

    def timed(*args):
        t0 = time.perf_counter_ns()
        kernel(*args)
        times.append(time.perf_counter_ns() - t0)

    original = runner.run_kernel
    runner.run_kernel = lambda scheme: timed
    try:
        for _ in range(repeat):
            runner.simulate(rs)
    finally:
        runner.run_kernel = original
    return statistics.median(times) / rs.n_ticks / 1e3


def exchange_call_us() -> float:
    """µs of one leader exchange called from Python (what a networked site's tick pays)."""
    from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH
    from teleop.link import exchange
    from teleop.site import sites

    rs = system.spec(scenario.load(TEST_B), "s2", "B", duration_s=1.0)
    site = sites.Leader(rs)
    prof = system.link(rs).d1.compiled()
    arrived, held = np.zeros((1, exchange.ARRIVED_WIDTH)), np.zeros(BODY_WIDTH)
    used, ev, out = np.empty(REMOTE_WIDTH), np.zeros(4), np.empty(BODY_WIDTH)
    row = trajectory.records(outputs.FLUSH_ROWS, site.width)[0]   # a site's row, as its recorder gives it
    h, n_sub = rs.period_ns * 1e-9 / rs.scenario.run.substeps, rs.scenario.run.substeps
    return 1e6 * median_s(lambda: site.step(arrived, 0, held, 0.5, h, n_sub, True, prof, 0.1, 0.0, used, ev, row, out),
                          n=20_000)


def wire_us() -> tuple[float, float]:
    """µs to encode and to decode one state message."""
    from teleop.net import wire

    data = wire.encode_state("bench", "leader", 7, 7_000_000, time.time_ns(), 0.1, 0.2, 0.3, 0.4, None, 0, False,
                             0.0, 0.0, 0.0, 0.0, 0.0)
    enc = 1e6 * median_s(lambda: wire.encode_state("bench", "leader", 7, 7_000_000, 1, 0.1, 0.2, 0.3, 0.4, None, 0,
                                                   False, 0.0, 0.0, 0.0, 0.0, 0.0), n=20_000)
    dec = 1e6 * median_s(lambda: wire.decode(data, run_id="bench", sender="leader"), n=20_000)
    return enc, dec


def _pids(out: Path) -> dict[str, int]:
    found = {}
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        for name in PROGRAMS:
            if b"-m" in cmd and name.encode() in cmd and any(str(out).encode() in c for c in cmd):
                found[name] = int(pid)
    return found


def _threads(pid: int) -> dict[str, tuple[str, int, int]]:
    """tid -> (thread name with its number dropped, user ticks, system ticks); the main thread is
    the process's loop."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            stat = Path(f"/proc/{pid}/task/{tid}/stat").read_text()
        except OSError:
            continue
        comm = stat[stat.index("(") + 1:stat.rindex(")")]
        name = "site or proxy loop (Python)" if tid == str(pid) else re.sub(r"-?\d+$", "-*", comm)
        fields = stat[stat.rindex(")") + 2:].split()
        out[tid] = (name, int(fields[11]), int(fields[12]))
    return out


def _recorded_s(rs, stages) -> float:
    """Run time both sites have recorded so far in their rows.f64 (in the launch's stage)."""
    return max((min(outputs.recorded_s(stage / site / "rows.f64", trajectory.width(rs.laws, site), rs.period_ns * 1e-9)
                    for site in ("leader", "follower")) for stage in stages), default=0.0)


def thread_cpu(duration_s: float = 30.0, window_s: float = 15.0) -> dict[str, dict[str, tuple[float, float]]]:
    """A real-time launch of duration_s; over window_s in its middle, per process and thread
    name: (user, system) µs of CPU per tick."""
    from teleop.apps.launch import launch

    rs = system.spec(scenario.load(TEST_B), "s2", "B", None, duration_s)
    result: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        runner_thread = threading.Thread(target=lambda: result.update(
            m=launch(rs, TEST_B, [], "realtime", out, direct=False, force=False, progress=False)))
        runner_thread.start()
        # The window starts in the run's middle: once both sites have recorded that much (their
        # rows.f64, flushed every second), however long the start-up took.
        deadline = time.monotonic() + 120.0
        while (runner_thread.is_alive() and time.monotonic() < deadline
               and _recorded_s(rs, Path(tmp).glob(f".{out.name}.partial-*")) < (duration_s - window_s) / 2):
            time.sleep(0.05)
        pids = _pids(Path(tmp))
        before = {name: _threads(pid) for name, pid in pids.items()}
        t0 = time.monotonic()
        time.sleep(window_s)
        after = {name: _threads(pid) for name, pid in pids.items()}
        elapsed = time.monotonic() - t0
        runner_thread.join()
    hz, ticks = os.sysconf("SC_CLK_TCK"), elapsed * 1e9 / rs.period_ns
    usage = {}
    for name in pids:
        user, sys_ = Counter(), Counter()
        for tid, (thread, u, s) in after[name].items():
            if tid in before[name]:
                user[thread] += u - before[name][tid][1]
                sys_[thread] += s - before[name][tid][2]
        usage[name] = {t: (1e6 * user[t] / hz / ticks, 1e6 * sys_[t] / hz / ticks)
                       for t in sorted(user, key=lambda t: -(user[t] + sys_[t])) if user[t] + sys_[t] > 0}
    return usage


def bench_tick(repeat: int, duration_s: float = 30.0, window_s: float = 15.0) -> None:
    kernel = kernel_per_tick(repeat)
    call = exchange_call_us()
    enc, dec = wire_us()
    print(f"tick profile, in-process: the compiled run {kernel:.2f} us per exchange tick (both sites, median of "
          f"{repeat} runs of 100 s); one site's exchange called from Python {call:.2f} us; a state message: "
          f"encode {enc:.2f} us, decode {dec:.2f} us")
    for name, threads in thread_cpu(duration_s, window_s).items():
        total = sum(u + s for u, s in threads.values())
        parts = ", ".join(f"{t} {u + s:.0f} (sys {s:.0f})" for t, (u, s) in list(threads.items())[:5])
        print(f"tick profile, real time, {name}: {total:.0f} us of CPU per tick: {parts}")
