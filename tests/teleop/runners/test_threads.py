"""The in-process run with each site in a thread of its own (simulate(threads=2)): the same bits as
one thread, whatever the link does and however the threads wait; the turns the sites take
(`_runnable`); a thread that fails; the kernels run as Python."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from teleop.config import scenario, system
from teleop.kernels import atomic
from teleop.kernels.jit import Kernel, kernel
from teleop.runners import inprocess as runner
from teleop.runners import networks

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"

LINKS = {
    "test B": [],
    "jitter, reorder, duplicates, losses, dropouts": [
        "delay.d1=constant:0.15;jitter=normal:sigma=0.01;reorder=true;duplicate=0.02",
        "delay.d2=sine:mean=0.3,amp=0.1,period=4;jitter=pareto:sigma=0.02", "link.loss_d2=ge:p=0.05,r=0.3",
        'link.dropouts=[["d1", 3.0, 0.05], ["d2", 5.0, 0.4], ["both", 8.0, 1.5]]'],
    "rate, slots, corruption": ["delay.d1=constant:0.1;slot=5,20;rate=200;corrupt=0.01", "delay.d2=constant:0.07"],
}


def _same(a, b) -> None:
    assert sorted(a.trajectory) == sorted(b.trajectory)
    assert [k for k in a.trajectory if a.trajectory[k].tobytes() != b.trajectory[k].tobytes()] == []
    assert repr(a.metrics) == repr(b.metrics)
    for d in a.link_series:
        assert all(x.tobytes() == y.tobytes() for x, y in zip(a.link_series[d], b.link_series[d]))


@pytest.mark.parametrize("scheme", ["B", "wave"])
@pytest.mark.parametrize("link", list(LINKS))
def test_two_threads_give_the_bits_of_one(scheme, link, monkeypatch):
    rs = system.spec(scenario.load(TEST_B, LINKS[link]), "s2", scheme, seed=3, duration_s=12.0, perturb_initial=True)
    one = runner.simulate(rs, threads=1)
    threaded = []
    real = runner._run_in_threads
    monkeypatch.setattr(runner, "_run_in_threads", lambda *a: (threaded.append(True), real(*a)))
    _same(one, runner.simulate(rs, threads=2))
    assert threaded == [True]   # the delays let the sites run apart: two threads ran
    if link != "test B":
        assert one.metrics["events"]   # the link came and went: events of both sites, merged in tick order


def test_a_link_without_delay_runs_in_one_thread(monkeypatch):
    rs = system.spec(scenario.load(TEST_B, ["delay.d1=constant:0", "delay.d2=constant:0.001"]), "s2", "pd",
                     duration_s=3.0)
    monkeypatch.setattr(runner, "_run_in_threads", lambda *a: pytest.fail("a lead under MIN_LEAD ran in threads"))
    net = networks.network(rs, system.link(rs), runner.SIMULATE_RUN_ID)
    assert min(runner.leads((net.earliest["d1"], net.earliest["d2"]), rs.period_ns, rs.n_ticks)) < runner.MIN_LEAD
    _same(runner.simulate(rs, threads=1), runner.simulate(rs, threads=2))


@st.composite
def _releases(draw):
    """A direction's release times [ticks of 10 ns] of n messages: never before the send, FIFO or not."""
    n = draw(st.integers(1, 40))
    delays = draw(st.lists(st.integers(0, 60), min_size=n, max_size=n))
    rel = np.arange(n, dtype=np.int64) * 10 + np.array(delays, dtype=np.int64) * draw(st.sampled_from([1, 3, 10]))
    if draw(st.booleans()):
        rel = np.maximum.accumulate(rel)   # FIFO
    return rel, draw(st.integers(0, n - 1))


@settings(max_examples=300, deadline=None)
@given(_releases())
def test_a_site_runs_exactly_the_ticks_whose_messages_are_sent(case):
    rel, other_done = case
    n, period = rel.size, 10
    earliest = np.minimum.accumulate(rel[::-1])[::-1].copy()
    upto = runner._runnable(earliest, other_done, period, n)
    # tick j takes the messages released by j·period; those after other_done are not written yet
    allowed = [j for j in range(n) if not np.any(rel[other_done + 1:] <= j * period)]
    assert upto == (allowed[-1] + 1 if allowed else 0) and allowed == list(range(upto))
    assert upto >= min(n, other_done + 1)   # the site behind may always run: no turn is ever stuck


def test_a_site_thread_that_fails_stops_the_run_with_its_error(monkeypatch):
    rs = system.spec(scenario.load(TEST_B), "s2", "B", duration_s=2.0)
    leader, _ = runner.thread_kernels(rs.laws)

    def broken(*args):
        raise RuntimeError("the follower's thread failed")

    monkeypatch.setattr(runner, "thread_kernels", lambda scheme: (leader, broken))
    with pytest.raises(RuntimeError, match="the follower's thread failed"):   # the leader, left waiting, stopped
        runner.simulate(rs, threads=2)


@kernel
def _publish_then_read(a):
    atomic.store_release(a, 1, atomic.load_acquire(a, 0) + 5)
    return atomic.load_acquire(a, 1)


def test_atomic_loads_and_stores_order_memory():
    a = np.array([3, 0], np.int64)
    assert _publish_then_read(a) == 8 and a.tolist() == [3, 8]
    fresh = Kernel(_publish_then_read.py_func, {"cache": False}).dispatcher   # compiled here: its IR can be read
    fresh(a)
    ir = fresh.inspect_llvm(fresh.signatures[0])
    assert "load atomic i64" in ir and " acquire" in ir and "store atomic i64" in ir and " release" in ir


def test_threads_that_give_up_waiting_and_sleep_give_the_same_bits(monkeypatch):
    rs = system.spec(scenario.load(TEST_B, LINKS["jitter, reorder, duplicates, losses, dropouts"]), "s2", "B",
                     duration_s=6.0)
    one = runner.simulate(rs, threads=1)
    for patience in (0, 1, 5):   # every wait, or nearly, goes back to Python and sleeps
        monkeypatch.setattr(runner, "PATIENCE", patience)
        _same(one, runner.simulate(rs, threads=2))


def test_a_run_with_the_kernels_as_python():
    """NUMBA_DISABLE_JIT: the kernels, and the atomics, run as Python (slowly: a short run)."""
    code = ("from teleop.config import scenario, system; from teleop.runners import inprocess as r; "
            f"rs = system.spec(scenario.load({str(TEST_B)!r}), 's2', 'B', duration_s=0.03); "
            "a, b = r.simulate(rs, threads=1), r.simulate(rs, threads=2); "
            "print(a.trajectory['q_m'].shape, all(a.trajectory[k].tobytes() == b.trajectory[k].tobytes() for k in a.trajectory))")
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["(30,", "2)", "True"]


def test_apart_keeps_vectors_and_refuses_other_shapes():
    x, y = np.arange(3.0), np.arange(5, dtype=np.int64)
    a, b = runner.apart(x, y)
    assert a.tolist() == x.tolist() and b.tolist() == y.tolist() and a.flags.c_contiguous and b.flags.writeable
    assert abs(a.ctypes.data - b.ctypes.data) >= 64 and a.ctypes.data % 64 == 0
    with pytest.raises(ValueError, match="vectors only"):
        runner.apart(np.zeros((2, 2)))
