"""Real-time link failures on real processes: the proxy killed and restarted, a site killed.

Each test runs `teleop launch` as a user would, waits until the run is well under way, kills one
of its processes with SIGKILL, and reads what the launcher and the sites report.
"""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import host
import numpy as np
import psutil
import pytest
import waits

from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER  # the layout of the paper's scheme (these runs')

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"
pytestmark = pytest.mark.slow


def _start(out: Path, duration: float) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "teleop.apps.cli", "launch", str(TEST_B), "--case", "s2", "--scheme", "B",
           "--clock", "realtime", "--duration", str(duration), "--out", str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_sim_time(launcher: subprocess.Popen, out: Path, t_s: float, timeout_s: float = 120.0) -> None:
    """Until the follower has recorded t_s seconds (read from the launcher's staging directory)."""
    def recorded_s():
        stage = next(out.parent.glob(f".{out.name}.partial-*"), None)
        return waits.recorded_s(stage / "follower" / "rows.f64", trajectory.width(PAPER, "follower")) if stage else 0.0

    waits.until(lambda: recorded_s() >= t_s, timeout_s, f"the run reaching t = {t_s} s", poll_s=0.05,
                procs=[launcher])


def _kill(launcher: subprocess.Popen, module: str) -> int:
    for child in psutil.Process(launcher.pid).children():
        if module in child.cmdline():
            child.send_signal(signal.SIGKILL)
            return child.pid
    raise AssertionError(f"no {module} child")


def _finish(launcher: subprocess.Popen, timeout_s: float = 90.0) -> tuple[int, str]:
    children = psutil.Process(launcher.pid).children(recursive=True)
    _, err = launcher.communicate(timeout=timeout_s)
    # Every child exits (a zombie has exited, only its parent has not read its status yet).
    _, alive = psutil.wait_procs(children, timeout=5)
    left = [p.pid for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]
    assert not left, f"processes left behind: {left}"
    return launcher.returncode, err


def _states(events, site):
    """The site's transitions, brief bridges left out."""
    return [(e["to"], e["reason"]) for e in events
            if e["site"] == site and e["to"] != "bridging" and (e["from"], e["to"]) != ("bridging", "ok")]


def test_proxy_killed_both_sites_stop_safely_and_recover_when_it_is_back(tmp_path):
    def attempt(k):
        out = tmp_path / f"run{k}"
        launcher = _start(out, 14.0)   # a new proxy starts in 1-4 s here (imports, kernels from the cache)
        _wait_sim_time(launcher, out, 3.0)
        _kill(launcher, "netem")
        code, err = _finish(launcher)
        assert code == 0, err
        assert "netem exited with status -9" in err and "restarting it" in err
        m = json.loads((out / "metrics.json").read_text())
        for site in ("leader", "follower"):
            states = _states(m["events"], site)
            stops = [i for i, (to, why) in enumerate(states) if to == "safe_stop" and why in ("remote_gone", "timeout")]
            assert stops, (site, states)
            assert ("ok", "healthy") in states[stops[0]:], (site, states)
            assert m["supervision"][site]["safe_stops"] >= 1
        assert m["processes"]["netem"]["restarts"][0]["exit"] == -9

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


@pytest.mark.parametrize("victim, survivor", [("leader_site", "follower"), ("follower_site", "leader")])
def test_a_site_killed_the_other_stops_safely_and_the_launcher_says_so(tmp_path, victim, survivor):
    out = tmp_path / "run"
    launcher = _start(out, 10.0)
    _wait_sim_time(launcher, out, 3.0)
    _kill(launcher, victim)
    code, err = _finish(launcher)
    dead = victim.removesuffix("_site")
    assert code == 1, err
    assert f"{dead} exited with status -9" in err and f"{survivor}: link safe_stop" in err, err
    kept = out.with_name(out.name + ".failed")
    assert str(kept) in err and not out.exists()
    events = [json.loads(x) for x in (kept / survivor / "events.jsonl").read_text().splitlines()]
    assert events[-1]["to"] == "safe_stop", events   # (remote_gone, or timeout if it was already bridging)
    if survivor == "follower":  # the robot is at rest when the launcher stops it
        rows = np.fromfile(kept / "follower" / "rows.f64").reshape(-1, trajectory.width(PAPER, "follower"))
        v_s = trajectory.split(rows, trajectory.columns(PAPER, "follower"))["v_s"]
        assert np.all(np.abs(v_s[-1]) < 0.05), v_s[-1]
    else:  # the operator was alerted
        assert "ALERT" in (kept / "leader" / "stderr.log").read_text() and "ALERT" in err
