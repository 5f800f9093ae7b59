"""Real-time link failures on real processes: the proxy killed and restarted, a site killed.

Each test runs `teleop launch` as a user would, waits until the run is well under way, kills one
of its processes with SIGKILL, and reads what the launcher and the sites report.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from teleop import trajectory

ROOT = Path(__file__).resolve().parents[2]
TEST_B = ROOT / "scenarios" / "test_b.toml"
pytestmark = pytest.mark.slow


def _start(out: Path, duration: float) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "teleop.cli", "launch", str(TEST_B), "--case", "s2", "--setting", "B",
           "--clock", "realtime", "--duration", str(duration), "--out", str(out)]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_sim_time(out: Path, t_s: float, timeout_s: float = 120.0) -> None:
    """Until the follower has recorded t_s seconds (read from the launcher's staging directory)."""
    deadline = time.monotonic() + timeout_s
    width = trajectory.FOLLOWER_WIDTH * 8
    while time.monotonic() < deadline:
        for stage in out.parent.glob(f".{out.name}.partial-*"):
            rows = stage / "follower" / "rows.f64"
            if rows.exists() and rows.stat().st_size / width * 1e-3 >= t_s:
                return
        time.sleep(0.05)
    raise AssertionError(f"the run never reached t = {t_s} s")


def _kill(launcher: subprocess.Popen, module: str) -> int:
    for child in psutil.Process(launcher.pid).children():
        if module in child.cmdline():
            child.send_signal(signal.SIGKILL)
            return child.pid
    raise AssertionError(f"no {module} child")


def _finish(launcher: subprocess.Popen, timeout_s: float = 90.0) -> tuple[int, str]:
    children = [c.pid for c in psutil.Process(launcher.pid).children(recursive=True)]
    _, err = launcher.communicate(timeout=timeout_s)
    time.sleep(0.2)
    alive = [p for p in children if psutil.pid_exists(p) and psutil.Process(p).status() != psutil.STATUS_ZOMBIE]
    assert not alive, f"processes left behind: {alive}"
    return launcher.returncode, err


def _states(events, site):
    """The site's transitions, brief bridges left out."""
    return [(e["to"], e["reason"]) for e in events
            if e["site"] == site and e["to"] != "bridging" and (e["from"], e["to"]) != ("bridging", "ok")]


def test_proxy_killed_both_sites_stop_safely_and_recover_when_it_is_back(tmp_path):
    out = tmp_path / "run"
    launcher = _start(out, 14.0)   # a new proxy starts in 1-4 s here (imports, kernels from the cache)
    _wait_sim_time(out, 3.0)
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


@pytest.mark.parametrize("victim, survivor", [("leader_site", "follower"), ("follower_site", "leader")])
def test_a_site_killed_the_other_stops_safely_and_the_launcher_says_so(tmp_path, victim, survivor):
    out = tmp_path / "run"
    launcher = _start(out, 10.0)
    _wait_sim_time(out, 3.0)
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
        rows = np.fromfile(kept / "follower" / "rows.f64").reshape(-1, trajectory.FOLLOWER_WIDTH)
        v_s = trajectory.split(rows, trajectory.FOLLOWER_COLUMNS)["v_s"]
        assert np.all(np.abs(v_s[-1]) < 0.05), v_s[-1]
    else:  # the operator was alerted
        assert "ALERT" in (kept / "leader" / "stderr.log").read_text() and "ALERT" in err
