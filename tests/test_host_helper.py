"""tests/helpers/host.py: a real-time attempt is retried; three failures fail; two failures on a
starved host (its CPU stolen, or slow) are inconclusive: skipped."""

import host
import pytest


def _ticks(steal_per_call):
    """A fake /proc/stat whose steal grows by the next share of each 1000 jiffies."""
    state = {"steal": 0, "total": 0, "shares": iter(steal_per_call)}

    def ticks():
        share = next(state["shares"])
        state["steal"] += int(1000 * share)
        state["total"] += 1000
        return state["steal"], state["total"]

    return ticks


PROBE = host._loop_ns   # the real probe (the fixture below fakes it)


def _speeds(ns_per_call):
    """A fake speed probe returning the next time per iteration of each call."""
    it = iter(ns_per_call)
    return lambda: next(it)


@pytest.fixture(autouse=True)
def quick(monkeypatch):
    """No pause between attempts, and a CPU at the reference's speed unless a test says otherwise."""
    monkeypatch.setattr(host, "_loop_ns", lambda: host.REFERENCE_NS)


def _failing(k):
    raise AssertionError(f"attempt {k} late")


def test_a_passing_retry_returns_its_value(monkeypatch):
    calls = []

    def attempt(k):
        calls.append(k)
        assert k == 1, "first one late"
        return "ok"

    assert host.retried(attempt) == "ok" and calls == [0, 1]


def test_three_failures_on_a_quiet_host_fail(monkeypatch):
    monkeypatch.setattr(host, "_cpu_ticks", _ticks([0, 0.01, 0, 0.01, 0, 0.01]))
    with pytest.raises(AssertionError, match="attempt 2 late"):
        host.retried(_failing)


def test_two_failures_on_a_starved_host_are_inconclusive(monkeypatch):
    calls = []

    def failing(k):
        calls.append(k)
        _failing(k)

    monkeypatch.setattr(host, "_cpu_ticks", _ticks([0, 0.3, 0, 0.2]))
    with pytest.raises(pytest.skip.Exception, match="inconclusive: 2 .*30.0% of the CPU stolen.*20.0%"):
        host.retried(failing)
    assert calls == [0, 1]


def test_a_quiet_failure_then_starved_ones_fail(monkeypatch):
    monkeypatch.setattr(host, "_cpu_ticks", _ticks([0, 0.01, 0, 0.3, 0, 0.3]))   # quiet, starved, starved
    with pytest.raises(AssertionError, match="attempt 2 late"):
        host.retried(_failing)


def test_two_failures_on_a_slow_cpu_are_inconclusive(monkeypatch):
    """Steal the hypervisor does not report: the CPU runs slower (before, after each attempt)."""
    r = host.REFERENCE_NS
    monkeypatch.setattr(host, "_loop_ns", _speeds([3 * r, 5 * r, 2 * r, 2 * r]))
    with pytest.raises(pytest.skip.Exception, match="inconclusive.*4.0x slower.*2.0x slower"):
        host.retried(_failing)


def test_one_attempt_at_full_speed_makes_the_failures_count(monkeypatch):
    r = host.REFERENCE_NS
    monkeypatch.setattr(host, "_loop_ns", _speeds([r, 1.5 * r, 3 * r, 5 * r, 4 * r, 6 * r]))
    with pytest.raises(AssertionError, match="attempt 2 late"):
        host.retried(_failing)


def test_the_speed_probe_measures_a_time_per_iteration():
    assert 0 < PROBE() < 1e5    # ns per iteration: 20-35 on a quiet host, 80-490 seen on a slow one
