"""The rows every bench prints, whatever the groups: what this host gives a lone real-time loop
(first) and the CPU steal over the whole bench (last)."""

import time

from teleop.apps.bench.table import RESULTS
from teleop.host import cpu_ticks


def bench_host(seconds: float = 5.0) -> None:
    """What this host gives a lone real-time loop right now: the reference for the real-time tails
    (one 1 kHz loop paced like a site's, teleop.net.pacing, nothing else of ours running)."""
    from teleop.net import pacing

    pacing.tighten_timer_slack()
    n = int(seconds * 1000)
    start = time.perf_counter_ns() + 10_000_000
    late = sorted(pacing.pace(start + j * 1_000_000) for j in range(n))
    RESULTS.append(("host: a lone paced loop, lateness p99 (reference)", f"{late[int(0.99 * n)] * 1e-6:.2f} ms", "-",
                    True))
    print(f"host: a lone 1 kHz paced loop, {seconds:g} s: lateness p50 {late[n // 2] * 1e-6:.3f} / "
          f"p99 {late[int(0.99 * n)] * 1e-6:.3f} / max {late[-1] * 1e-6:.3f} ms")


def print_steal(steal0: tuple | None) -> None:
    """The CPU steal since steal0 (cpu_ticks() at the bench's start), where the host reports it."""
    steal1 = cpu_ticks()
    if steal0 and steal1 and steal1[1] > steal0[1]:
        print(f"host: CPU steal during the bench {100 * (steal1[0] - steal0[0]) / (steal1[1] - steal0[1]):.1f} % "
              f"(time the hypervisor gave this machine's CPUs to others)")
