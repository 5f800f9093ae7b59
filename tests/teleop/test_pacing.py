"""Pacing to absolute deadlines, and the SCHED_FIFO option (teleop/pacing.py)."""

import os
import time

import pytest

from teleop import pacing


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


def test_the_probe_leaves_the_process_as_it_was():
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    try:
        pacing.probe_priority(5)
    except pacing.PriorityError:
        pytest.skip("SCHED_FIFO is not permitted here")   # the refusal itself is tested above
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before
