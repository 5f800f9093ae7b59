"""Recovery with hysteresis, on real processes in real time: the proxy frozen (SIGSTOP, then
SIGCONT) as a stalled host or a paused VM would freeze it.

A 1.2 s freeze: every site stops safely once and recovers once, never stop, recover, stop again
while the backlog the proxy releases at once drains (issue 13). An 80 ms freeze: bridged by the
estimator, no safe stop at all."""

import importlib.util
import json
import signal
import time
from pathlib import Path

import host
import psutil
import pytest

# The launcher helpers of the other real-time failure tests (a test module, not a package).
_spec = importlib.util.spec_from_file_location("_link_failures", Path(__file__).with_name("test_link_failures.py"))
_lf = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_lf)
_finish, _start, _states, _wait_sim_time = _lf._finish, _lf._start, _lf._states, _lf._wait_sim_time

pytestmark = pytest.mark.slow


def _freeze(launcher, module: str, seconds: float) -> None:
    child = next(c for c in psutil.Process(launcher.pid).children() if module in c.cmdline())
    child.send_signal(signal.SIGSTOP)
    try:
        time.sleep(seconds)
    finally:
        child.send_signal(signal.SIGCONT)


def _steady(out: Path, timeout_s: float = 60.0) -> float:
    """Wait until both sites' links are ok (their events so far, in the staging directory); the
    follower's simulated time then [s]."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        for stage in out.parent.glob(f".{out.name}.partial-*"):
            last = {}
            try:   # a site that has not started writes nothing yet
                for site in ("leader", "follower"):
                    lines = (stage / site / "events.jsonl").read_text().splitlines()
                    last[site] = json.loads(lines[-1])["to"] if lines else "ok"
                rows = (stage / "follower" / "rows.f64").stat().st_size
            except FileNotFoundError:
                continue
            if set(last.values()) == {"ok"}:
                return rows / (8 * _lf.trajectory.width(_lf.PAPER, "follower")) * 1e-3
        time.sleep(0.05)
    raise AssertionError("the links never settled to ok")


def _run_with_freeze(tmp_path: Path, at_s: float, seconds: float, duration: float) -> list[dict]:
    """The run's link events from the freeze on (a loaded host can stop a link at start-up too:
    that is not what is tested here)."""
    tmp_path.mkdir(parents=True, exist_ok=True)
    out = tmp_path / "run"
    launcher = _start(out, duration)
    _wait_sim_time(launcher, out, at_s)
    at_s = _steady(out)
    _freeze(launcher, "netem", seconds)
    code, err = _finish(launcher)
    assert code == 0, err
    m = json.loads((out / "metrics.json").read_text())
    return [e for e in m["events"] if e["t"] >= at_s - 0.2]


def test_a_long_freeze_gives_one_safe_stop_and_one_recovery_per_site(tmp_path):
    def attempt(k):
        events = _run_with_freeze(tmp_path / f"a{k}", 4.0, 1.2, 16.0)
        for site in ("leader", "follower"):
            states = _states(events, site)
            stops = [s for s in states if s[0] == "safe_stop"]
            recoveries = [s for s in states if s == ("ok", "healthy")]
            assert len(stops) == 1 and len(recoveries) == 1, (site, [(round(e["t"], 3), e["to"], e["reason"])
                                                                     for e in events if e["site"] == site])
            assert states[-1] == ("ok", "healthy"), (site, states)

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_a_short_freeze_is_bridged(tmp_path):
    def attempt(k):
        events = _run_with_freeze(tmp_path / f"a{k}", 3.0, 0.08, 6.0)
        for site in ("leader", "follower"):
            stops = [(e["t"], e["reason"]) for e in events if e["site"] == site and e["to"] == "safe_stop"]
            assert not stops, (site, stops)
        assert any(e["to"] == "bridging" for e in events), events

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py
