"""Waiting for wall-clock deadlines in the real-time processes (the sites' ticks, the proxy's releases).

A deadline is absolute (time.perf_counter_ns), so lateness never accumulates into drift. The wait
sleeps all the way: no final busy-wait, whose CPU the three processes on two cores cannot spare
(a spinning site delays the proxy and the other site more than its spin gains it). Linux wakes a
sleeper up to the thread's timer slack (50 µs by default) after the deadline; `tighten_timer_slack`
sets it to 1 µs (measured: median lateness of a 1 kHz loop 98 → 46 µs).

`--rt-priority N` (use_priority) runs a process under SCHED_FIFO, where the system allows it.
Under the normal scheduler, `short_slice` asks for the shortest time slice (Linux 6.12 and later,
EEVDF): a loop woken at its deadline then preempts what runs on its core at once, instead of
waiting out that task's slice (0.75 ms and more), which it did whenever both cores were busy
(a browser drawing the console's page beside the run: single ticks late by 0.5-1 ms).
"""

import ctypes
import os
import platform
import sys
import time

from teleop.errors import UserError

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


# sched_setattr(2): a fair task's sched_runtime is the slice it asks for (Linux 6.12+; earlier
# kernels accept and ignore it). SLICE_NS is the least the kernel grants.
SLICE_NS = 100_000
_SCHED_SETATTR = {"x86_64": 314, "aarch64": 274}   # the syscall's number
_SCHED_OTHER = 0


class _SchedAttr(ctypes.Structure):
    _fields_ = [("size", ctypes.c_uint32), ("sched_policy", ctypes.c_uint32), ("sched_flags", ctypes.c_uint64),
                ("sched_nice", ctypes.c_int32), ("sched_priority", ctypes.c_uint32),
                ("sched_runtime", ctypes.c_uint64), ("sched_deadline", ctypes.c_uint64),
                ("sched_period", ctypes.c_uint64)]


def short_slice() -> bool:
    """Ask for a time slice of SLICE_NS for this thread under the normal scheduler (its nice kept;
    threads created later do not inherit it). Returns whether the kernel took the request (a
    kernel before 6.12 takes it and keeps its own slice)."""
    number = _SCHED_SETATTR.get(platform.machine())
    if not sys.platform.startswith("linux") or number is None:
        return False
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_policy=_SCHED_OTHER,
                      sched_nice=os.getpriority(os.PRIO_PROCESS, 0), sched_runtime=SLICE_NS)
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.syscall(number, 0, ctypes.byref(attr), 0) == 0
    except (OSError, AttributeError):
        return False


def pace(deadline_ns: int) -> int:
    """Sleep until the absolute deadline (time.perf_counter_ns); the lateness [ns] (0 if on time)."""
    now = time.perf_counter_ns()
    if deadline_ns > now:
        time.sleep((deadline_ns - now) * 1e-9)
        now = time.perf_counter_ns()
    return max(0, now - deadline_ns)


class PriorityError(UserError):
    """A real-time priority that cannot be had here (the message says why and what grants it)."""


def check_priority(priority: int | None) -> None:
    """Raise PriorityError unless priority is None or an int in [1, 99]."""
    if priority is not None and (type(priority) is not int or not 1 <= priority <= 99):
        raise PriorityError(f"--rt-priority {priority!r}: a SCHED_FIFO priority is an integer in 1..99")


def use_priority(priority: int | None) -> str:
    """Run this process under SCHED_FIFO at `priority` (None: leave the normal scheduler); call it
    before Zenoh starts its threads, which inherit it. Returns the policy in force, for meta.json.

    Why: the three processes share two cores with each other and the host; under the normal
    scheduler a tick waits behind whatever else is runnable. Raises
    PriorityError if the system refuses (it needs CAP_SYS_NICE or an RLIMIT_RTPRIO of at least
    priority: `ulimit -r`, or `cap_add: [SYS_NICE]` in Compose)."""
    check_priority(priority)
    if priority is None:
        return "normal"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (PermissionError, OSError) as exc:
        raise PriorityError(f"--rt-priority {priority}: SCHED_FIFO refused ({exc.strerror or exc}); it needs "
                            "CAP_SYS_NICE or an RLIMIT_RTPRIO >= the priority (ulimit -r; Compose: cap_add SYS_NICE)"
                            ) from None
    return f"SCHED_FIFO {priority}"


def probe_priority(priority: int | None) -> None:
    """Raise PriorityError now if use_priority(priority) would be refused, leaving this process as
    it was (the launcher checks before it starts anything)."""
    check_priority(priority)
    if priority is None:
        return
    before = os.sched_getscheduler(0), os.sched_getparam(0)
    use_priority(priority)
    os.sched_setscheduler(0, before[0], before[1])
