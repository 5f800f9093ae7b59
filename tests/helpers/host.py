"""The host under a real-time test: how much CPU it had to give (steal, and its speed).

A real-time run cannot keep its timing on CPUs that were given to another machine or to a noisy
neighbour. On this workplace's shared virtual machines that shows in two ways: as CPU steal,
0.1 % (quiet) to 36 % (seen), in bursts that an average over a run understates; and as steal the
hypervisor does not report, a CPU that simply runs slower (seen: a pure-Python loop 3-6 times
slower than on a quiet day, steal 0.3 %, a whole 100 s in-process run 4.5 times slower).

`retried` runs a real-time attempt up to three times and says what the host gave each failed
one: its steal and its speed (SPEED_PROBE's time per iteration, before and after the attempt,
against REFERENCE_NS). Three failures fail. Two failures in a row on a starved host (steal at
least STARVED, or a CPU at least SLOW times slower than the reference, in both) skip the test as
inconclusive (a real-time run says nothing about our code on a machine that had no real time to
give; a third attempt on such a host would cost a run and say no more), with the figures in the
skip's reason (`pytest -ra` lists it). A failure on a host that was not starved counts: only a
later pass saves the test.
"""

import statistics
import sys
import time

import pytest

from teleop.host import cpu_ticks as _cpu_ticks   # (steal, total) jiffies, None without /proc/stat

RETRY_PAUSE_S = 1.0
STARVED = 0.10   # the share of the CPU stolen in every attempt that makes their failures inconclusive
# The speed probe: a pure-Python loop of SPEED_PROBE iterations, timed. REFERENCE_NS is its time
# per iteration on a quiet 2-core host of this workplace, where the real-time figures of
# docs/performance.md were measured (CPython 3.11-3.13 on a 2 GHz Xeon: 20-35 ns; 30 ns taken).
# The three processes of a real-time run need ~1 core there (make bench's real-time CPU row): a CPU
# SLOW times slower cannot hold 1 kHz on two cores, whatever our code does.
SPEED_PROBE = 200_000
REFERENCE_NS = 30.0
SLOW = 2.0


def _loop_ns() -> float:
    """The speed probe's time per iteration [ns]: the median of three runs."""
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        s = 0
        for i in range(SPEED_PROBE):
            s += i
        times.append((time.perf_counter() - t0) / SPEED_PROBE * 1e9)
    return statistics.median(times)


class Steal:
    """The share of CPU time stolen while the block ran (0 where /proc/stat is absent)."""

    def __enter__(self):
        self._start = _cpu_ticks()
        self.share = 0.0
        return self

    def __exit__(self, *exc):
        end = _cpu_ticks()
        if self._start is not None and end is not None:
            self.share = (end[0] - self._start[0]) / max(1, end[1] - self._start[1])
        return False


class Host:
    """What the host gave a block: its CPU steal (Steal) and how much slower than REFERENCE_NS
    its CPU ran, from the speed probe before and after the block (the mean of the two)."""

    def __enter__(self):
        self.steal = Steal().__enter__()
        self._before = _loop_ns()
        self.slowdown = 1.0
        return self

    def __exit__(self, *exc):
        self.steal.__exit__(*exc)
        self.slowdown = (self._before + _loop_ns()) / 2 / REFERENCE_NS
        return False

    @property
    def starved(self) -> bool:
        return self.steal.share >= STARVED or self.slowdown >= SLOW

    def __str__(self) -> str:
        return f"{self.steal.share:.1%} of the CPU stolen, the CPU {self.slowdown:.1f}x slower than the reference"


def retried(attempt, attempts: int = 3, inconclusive_after: int = 2):
    """attempt(k) for k = 0, 1, ... until one passes (an AssertionError fails the attempt); the
    last failure is raised, or the test skipped once `inconclusive_after` attempts have failed,
    every one on a starved host (Host.starved). Each failed attempt's host figures go to stderr
    (the test's report)."""
    failed = []
    for k in range(attempts):
        host = Host()
        try:
            with host:
                return attempt(k)
        except AssertionError as exc:
            failed.append(host)
            print(f"real-time attempt {k + 1} of {attempts} failed, {host} meanwhile: "
                  f"{str(exc).splitlines()[0][:200]}", file=sys.stderr)
            if len(failed) >= inconclusive_after and all(h.starved for h in failed):
                pytest.skip(f"inconclusive: {len(failed)} real-time attempts failed while the host was starved "
                            f"({'; '.join(map(str, failed))}; last failure: {str(exc).splitlines()[0][:120]})")
            if k == attempts - 1:
                raise
        time.sleep(RETRY_PAUSE_S)
