"""Pacing to absolute deadlines, and the SCHED_FIFO option (teleop/net/pacing.py)."""

import os
import time

import pytest

from teleop.net import pacing


def test_pace_never_returns_before_the_deadline_and_reports_its_lateness():
    pacing.tighten_timer_slack()
    start = time.perf_counter_ns() + 2_000_000
    for j in range(50):
        deadline = start + j * 1_000_000
        late = pacing.pace(deadline)
        assert late >= 0 and time.perf_counter_ns() >= deadline
    assert pacing.pace(time.perf_counter_ns() - 5_000_000) >= 5_000_000   # a missed deadline: no sleep


@pytest.mark.parametrize("bad", [0, 100, -3, 2.5, "10"])
def test_a_priority_outside_1_to_99_is_refused_with_the_range(bad):
    with pytest.raises(pacing.PriorityError, match=r"1\.\.99"):
        pacing.check_priority(bad)


def test_no_priority_leaves_the_normal_scheduler():
    before = os.sched_getscheduler(0)
    assert pacing.use_priority(None) == "normal"
    assert os.sched_getscheduler(0) == before


def test_a_refused_priority_says_what_would_grant_it(monkeypatch):
    def refuse(pid, policy, param):
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with pytest.raises(pacing.PriorityError, match="CAP_SYS_NICE.*ulimit -r"):
        pacing.use_priority(10)


def test_the_probe_leaves_the_process_as_it_was(monkeypatch):
    # A scheduler that grants SCHED_FIFO, faked so that the test needs no privilege.
    state = {"policy": os.SCHED_OTHER, "priority": 0}

    def set_scheduler(pid, policy, param):
        state["policy"], state["priority"] = policy, param.sched_priority

    monkeypatch.setattr(os, "sched_setscheduler", set_scheduler)
    monkeypatch.setattr(os, "sched_getscheduler", lambda pid: state["policy"])
    monkeypatch.setattr(os, "sched_getparam", lambda pid: os.sched_param(state["priority"]))
    assert pacing.use_priority(5) == "SCHED_FIFO 5" and state == {"policy": os.SCHED_FIFO, "priority": 5}
    state.update(policy=os.SCHED_OTHER, priority=0)
    pacing.probe_priority(5)
    assert state == {"policy": os.SCHED_OTHER, "priority": 0}


def test_a_short_slice_is_asked_for_the_calling_thread_only():
    """In a thread of its own (the test's process keeps its slice): the kernel takes the request,
    and where it reports a thread's slice (/proc/thread-self/sched, Linux 6.12+) the slice is
    SLICE_NS and the nice value is kept; the process's other threads keep theirs."""
    import sys
    import threading

    def slice_ns(where="thread-self"):
        for line in open(f"/proc/{where}/sched"):
            if line.startswith("se.slice"):
                return int(line.split(":")[1])
        return None

    if not sys.platform.startswith("linux"):
        assert not pacing.short_slice()
        return
    seen = {}

    def ask():
        seen["before"], seen["nice"] = slice_ns(), os.getpriority(os.PRIO_PROCESS, 0)
        seen["took"] = pacing.short_slice()
        seen["after"], seen["nice after"] = slice_ns(), os.getpriority(os.PRIO_PROCESS, 0)

    worker = threading.Thread(target=ask)
    worker.start()
    worker.join()
    assert seen["took"] and seen["nice after"] == seen["nice"]
    if seen["before"] is not None:
        assert seen["after"] == pacing.SLICE_NS and slice_ns() != pacing.SLICE_NS
