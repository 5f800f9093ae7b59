"""Waiting for wall-clock deadlines in the real-time processes (the sites' ticks, the proxy's releases).

A deadline is absolute (time.perf_counter_ns), so lateness never accumulates into drift. The wait
sleeps all the way: no final busy-wait, whose CPU the three processes on two cores cannot spare
(a spinning site delays the proxy and the other site more than its spin gains it). Linux wakes a
sleeper up to the thread's timer slack (50 µs by default) after the deadline; `tighten_timer_slack`
sets it to 1 µs (measured: median lateness of a 1 kHz loop 98 → 46 µs).
"""

import ctypes
import sys
import time

_PR_SET_TIMERSLACK = 29   # prctl(2)
TIMER_SLACK_NS = 1_000


def tighten_timer_slack() -> bool:
    """Set this thread's timer slack to TIMER_SLACK_NS (Linux; threads created later inherit it).
    Returns whether it took effect."""
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(TIMER_SLACK_NS), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def pace(deadline_ns: int) -> int:
    """Sleep until the absolute deadline (time.perf_counter_ns); the lateness [ns] (0 if on time)."""
    now = time.perf_counter_ns()
    if deadline_ns > now:
        time.sleep((deadline_ns - now) * 1e-9)
        now = time.perf_counter_ns()
    return max(0, now - deadline_ns)
