"""The networked system against the in-process runner, and the launcher's failure handling."""

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import host
import numpy as np
import pytest
import waits
from faults import follower_fault

from teleop.apps.cli import main
from teleop.apps.launch import LaunchFailure, launch
from teleop.config import scenario, system
from teleop.recording import RerunSink
from teleop.results import trajectory
from teleop.runners import inprocess as runner
from teleop.schemes.paper import B as PAPER  # the layout of the paper's scheme (these runs')

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


@pytest.mark.parametrize("case, scheme", [("s0", "A"), ("s0", "B"), ("s2", "A"), ("s2", "B")])
def test_lockstep_equals_in_process_bit_for_bit(tmp_path, case, scheme, same_trajectory):
    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), case, scheme, 1, 20.0)
    m = launch(rs, path, [], "lockstep", tmp_path / "run", direct=False, force=False, progress=False)
    ref = runner.simulate(rs)
    same_trajectory(dict(np.load(tmp_path / "run" / "trajectory.npz")), ref.trajectory)
    for key, value in ref.metrics.items():
        if key != "link":
            assert m[key] == value, key
    for d in ("d1", "d2"):
        assert m["link"][d]["realised"] == ref.metrics["link"][d]["realised"], d
        assert m["link"][d]["assumption3"] == ref.metrics["link"][d]["assumption3"], d
    assert m["link"]["d1"]["rejected"] == 0 and m["link"]["d2"]["sent"] == 20000
    assert {p["outcome"] for p in m["processes"].values()} == {"completed"}, m["processes"]
    refused = {name: p["refused"] for name, p in m["processes"].items()}   # nothing refused on a clean run
    assert refused["netem"]["inbound_overflows"] == 0 and refused["follower"]["overflows"]["inbound"] == 0, refused


@pytest.mark.parametrize("scheme", ["pd", "wave", "tdpa"])
def test_every_scheme_in_lockstep_equals_in_process_bit_for_bit(tmp_path, scheme, same_trajectory):
    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s2", scheme, 3, 5.0)
    m = launch(rs, path, [], "lockstep", tmp_path / "run", direct=False, force=False, progress=False)
    ref = runner.simulate(rs)
    same_trajectory(dict(np.load(tmp_path / "run" / "trajectory.npz")), ref.trajectory)
    for key in ("rms_qdot_m", "rms_e_v", "channel_energy_min_J", "observed_energy_min_J"):
        assert m[key] == ref.metrics[key], key


def test_lockstep_direct_mode_equals_zero_delay(tmp_path, same_trajectory):
    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s0", "B", 1, 5.0)
    launch(rs, path, [], "lockstep", tmp_path / "run", direct=True, force=False, progress=False)
    same_trajectory(dict(np.load(tmp_path / "run" / "trajectory.npz")), runner.simulate(rs).trajectory)


def test_realtime_run_meets_loose_timing_and_agrees_with_in_process(tmp_path):
    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s2", "B", 1, 8.0)
    ref = runner.simulate(rs).metrics

    def attempt(k):
        m = launch(rs, path, [], "realtime", tmp_path / f"run{k}", direct=False, force=False, progress=False)
        for site in ("leader", "follower"):
            t = m["timing"][site]
            assert t["tick_lateness_ms"]["p50"] < 2.0 and abs(t["drift_ms"]) < 50.0, (site, t)
        for d in ("d1", "d2"):
            assert m["link"][d]["delay_error_ms"]["p50"] < 5.0, m["link"][d]
            assert m["link"][d]["delivered"] > 0.8 * m["link"][d]["sent"]
        for key in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"):
            assert m[key] == pytest.approx(ref[key], rel=0.10), key  # stated real-time tolerance: 10 %

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_launcher_stops_everything_when_a_child_dies(tmp_path):
    """Kill the follower mid-run: the launcher lets the leader stop safely, stops it, exits non-zero
    naming the follower, leaves no process."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "teleop.apps.cli", "launch", str(SCENARIOS / "test_b.toml"),
                             "--clock", "realtime", "--duration", "60", "--out", str(out)],
                            stderr=subprocess.PIPE, text=True, start_new_session=True)

    def three_children():
        ps = subprocess.run(["pgrep", "-a", "-P", str(proc.pid)], capture_output=True, text=True)
        found = {name: int(line.split()[0]) for line in ps.stdout.splitlines()
                 for name in ("netem", "leader_site", "follower_site") if f"-m {name}" in line}
        return found if len(found) == 3 else None

    children = waits.until(three_children, 60, "the launcher's three children", poll_s=0.1, procs=[proc])
    pids = list(children.values())

    def recorded_s():   # in the launcher's staging directory
        stage = next(out.parent.glob(f".{out.name}.partial-*"), None)
        return waits.recorded_s(stage / "follower" / "rows.f64", trajectory.width(PAPER, "follower")) if stage else 0.0

    # Well under way: both sites past their start-up (the follower has recorded 2 s).
    waits.until(lambda: recorded_s() >= 2.0, 60, "the follower recording 2 s", poll_s=0.05, procs=[proc])
    follower = children["follower_site"]
    os.kill(follower, signal.SIGKILL)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "follower exited with status -9" in err and "stopped the others" in err
    for pid in pids:
        assert not Path(f"/proc/{pid}").exists() or "zombie" in Path(f"/proc/{pid}/status").read_text().lower()
    # The run directory is never half-written; the processes' outputs are kept beside it, named.
    assert not out.exists() and [p.name for p in tmp_path.iterdir()] == ["run.failed"]
    assert f"outputs are in {out.with_name('run.failed')}" in err


def test_a_site_that_fails_fails_the_launch_with_its_outcome_and_traceback(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", follower_fault(tmp_path, 1.0))   # the follower raises at t = 1 s
    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s0", "B", 1, 3.0)
    with pytest.raises(LaunchFailure) as failure:
        launch(rs, path, [], "lockstep", tmp_path / "run", direct=False, force=False, progress=False,
               rerun=RerunSink("off"))
    kept = tmp_path / "run.failed"
    trace = kept / "follower" / "traceback.txt"   # named where it is kept, not where it was written
    said = str(failure.value)
    assert ("follower exited with status 1: follower: internal error: ValueError: injected fault (a bug, not your "
            f"input; the traceback is in {trace})") in said, said
    assert "faulty" in trace.read_text() and f"outputs are in {kept}" in said
    outcome = {site: json.loads((kept / site / "meta.json").read_text())["outcome"] for site in ("leader", "follower")}
    assert outcome == {"follower": "failed: internal error: ValueError: injected fault",
                       "leader": "terminated"}   # the launcher stopped it


def test_launch_refuses_bad_input_before_starting(tmp_path, capsys):
    rc = main(["launch", str(SCENARIOS / "test_b.toml"), "--netem", "constant:5", "--strict", "--out", str(tmp_path / "x")])
    assert rc == 2 and "exceeds the bound" in capsys.readouterr().err
    rc = main(["launch", str(SCENARIOS / "test_b.toml"), "--rt-priority", "0", "--out", str(tmp_path / "y")])
    assert rc == 2 and "1..99" in capsys.readouterr().err
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
