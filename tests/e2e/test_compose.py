"""The Docker Compose deployment end to end: the run agrees with the in-process runner, a profile
set at runtime reaches the follower through the proxy, and everything exits and goes away cleanly."""

import json
import time
from pathlib import Path
from types import SimpleNamespace

import host
import numpy as np
import pyarrow.parquet as pq
import pytest
import waits

from netem import messagelog
from teleop.config import scenario, system
from teleop.results import sitefiles
from teleop.runners import inprocess as runner

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = "scenarios/test_b.toml"
CASE, SCHEME = "s2", "B"            # the compose file's defaults: Test B s2, real time
DURATION_S = 10.0
RT_TOLERANCE = 0.10                  # relative: tests/teleop/site/test_networked.py's real-time tolerance
FIGURE8 = ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w")
SERVICES = ("netem", "leader", "follower", "report")
PROFILE_RUN_S = 30.0                 # room for two one-shot containers (a few seconds each) mid-run


@pytest.fixture(scope="module")
def compose_run(new_deployment, tmp_path_factory, timings):
    """One `docker-compose up --exit-code-from report report` of Test B s2, shortened, with the
    containers' final states read before `down` and the project's leftovers after it."""
    d = new_deployment(tmp_path_factory.mktemp("compose"), duration=DURATION_S)
    try:
        t0 = time.monotonic()
        up = d.run_through()
        elapsed = time.monotonic() - t0
        timings(f"compose up of Test B {CASE}, {DURATION_S:g} s, through its report", elapsed)
        containers = d.containers()
        logs = d.logs()
        d.down()
        yield SimpleNamespace(deployment=d, up=up, elapsed_s=elapsed, containers=containers, logs=logs,
                              left_containers=d.containers(), left_networks=d.networks())
    finally:
        d.down()


def test_compose_run_agrees_with_in_process(compose_run, new_deployment, tmp_path):
    def attempt(k):
        if k == 0:   # the module's run
            up, run_dir, logs = compose_run.up, compose_run.deployment.run_dir, compose_run.logs
        else:        # real time on a shared host: tests/helpers/host.py
            d = new_deployment(tmp_path / f"again{k}", duration=DURATION_S)
            try:
                up, logs = d.run_through(), d.logs()
            finally:
                d.down()
            run_dir = d.run_dir
        assert up.returncode == 0, f"up exited {up.returncode}:\n{up.stderr[-3000:]}\n{logs}"
        m = json.loads((run_dir / "metrics.json").read_text())
        assert (m["case"], m["scheme"], m["clock"], m["duration"]) == (CASE, SCHEME, "realtime", DURATION_S)
        traj = np.load(run_dir / "trajectory.npz")
        assert traj["t"].shape == (int(DURATION_S * 1000),)
        for site in ("leader", "follower"):
            assert m["processes"][site]["outcome"] == "completed"
        for direction in ("d1", "d2"):
            assert m["link"][direction]["sent"] == DURATION_S * 1000
            assert m["link"][direction]["delivered"] > 0.8 * m["link"][direction]["sent"], m["link"][direction]
        # A starved host (ticks hundreds of ms late) trips the link supervision and the run departs
        # from the reference: say so in the message.
        load = {s: (m["timing"][s]["tick_lateness_ms"]["p99"], m.get("supervision", {}).get(s, {}).get("safe_stops"))
                for s in ("leader", "follower")}
        for key in FIGURE8:
            assert m[key] == pytest.approx(ref[key], rel=RT_TOLERANCE), f"{key}; (tick lateness p99 [ms], safe stops): {load}"

    rs = system.spec(scenario.load(ROOT / SCENARIO), CASE, SCHEME, None, DURATION_S)
    ref = runner.simulate(rs).metrics
    host.retried(attempt)


def test_every_container_exits_cleanly_and_down_leaves_nothing(compose_run):
    states = {c["service"]: (c["status"], c["exit"]) for c in compose_run.containers}
    assert states == {s: ("exited", 0) for s in SERVICES}, states
    assert not any(c["oneoff"] for c in compose_run.containers)
    assert compose_run.left_containers == [] and compose_run.left_networks == [], \
        (compose_run.left_containers, compose_run.left_networks)


def test_runtime_profile_change_reaches_the_follower(started):
    _, T2 = system.spec(scenario.load(ROOT / SCENARIO), CASE, SCHEME, None, None).bounds

    def attempt(k):
        d = started(duration=PROFILE_RUN_S)
        try:
            t_healthy_ns = time.time_ns()
            connect = ("--run-id", d.run_id, "--connect", "tcp/netem:7447", "--secure", "/certs")
            # The operator's one-shot container, on the follower's network (whose only host is the proxy),
            # over mutual TLS as the operator identity (the only one the proxy answers).
            # A negative delay (a message arriving before it is sent) is refused in every mode, and nothing
            # changes. (A delay above the bound T2 is taken: Assumption 3 is reported, not a gate.)
            refused = d.operator("netem", "set", *connect, "constant:-0.05")
            assert refused.returncode == 1 and "refused" in refused.stderr and "negative" in refused.stderr, refused.stderr
            changed = d.operator("netem", "set", *connect, "--direction", "d2", "constant:0.05")
            t_set_ns = time.time_ns()
            assert changed.returncode == 0, changed.stderr
            assert "d2: constant:0.05 (epoch 1" in changed.stdout and "(epoch 0" in changed.stdout.split("d1: ")[1], changed.stdout
            assert d.wait_exited() == {"netem": 0, "leader": 0, "follower": 0}
            assert d.report().returncode == 0

            # Arrivals at the follower: seq, send wall, receive wall, imposed delay [ns].
            arr = sitefiles.arrivals(d.run_dir / "follower")   # kept as Parquet by the report
            sent, achieved_ms, imposed_ms = arr[:, 1], (arr[:, 2] - arr[:, 1]) * 1e-6, arr[:, 3] * 1e-6
            before = sent < t_healthy_ns
            after = sent > t_set_ns + int((T2 + 0.1) * 1e9)  # past the bound T2: the FIFO transition is over
            assert before.sum() > 500 and after.sum() > 1000, (before.sum(), after.sum(), "the set came too late in the run")
            assert np.median(imposed_ms[before]) > 100 and np.median(achieved_ms[before]) > 100
            assert np.allclose(imposed_ms[after], 50.0, rtol=0, atol=1e-3)
            assert 50.0 <= np.median(achieved_ms[after]) < 55.0, np.median(achieved_ms[after])

            # The proxy's log: every d2 message of the new epoch held exactly 50 ms once FIFO allows.
            log = pq.read_table(d.run_dir / "netem" / messagelog.PARQUET).to_pylist()
            rows = [r for r in log if r["direction"] == "d2" and r["epoch"] == 1]
            held_ms = np.array([r["release_ns"] - r["send_t_ns"] for r in rows]) * 1e-6
            assert len(rows) > 1000 and np.median(held_ms) == pytest.approx(50.0, abs=1e-3)
        finally:
            d.down()   # before another attempt, if any

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


FAULT_RUN_S = 30.0


def _wait_sim_time(d, t_s: float, timeout_s: float = 120.0) -> None:
    """Until the follower has recorded t_s seconds of the run (its rows.f64 on the host)."""
    from teleop.results import trajectory
    from teleop.schemes.paper import B as PAPER  # the layout of the paper's scheme (these runs')

    rows = d.run_dir / "follower" / "rows.f64"
    waits.until(lambda: waits.recorded_s(rows, trajectory.width(PAPER, "follower")) >= t_s, timeout_s,
                f"the run reaching t = {t_s} s", poll_s=0.1)


def _wait_both_stopped(d, wall_ns: int, timeout_s: float = 30.0) -> None:
    """Until both sites have written a safe stop at or after wall_ns to their events.jsonl."""
    waits.until(lambda: all(waits.safe_stop_after(d.run_dir / site / "events.jsonl", wall_ns)
                            for site in ("leader", "follower")),
                timeout_s, "both sites stopping safely", poll_s=0.05)


def _transitions(m, site):
    """A site's link transitions after t = 1 s (start-up aside), brief bridges left out."""
    return [e for e in m["events"] if e["site"] == site and e["t"] > 1.0
            and e["to"] != "bridging" and (e["from"], e["to"]) != ("bridging", "ok")]


def _finish(d) -> dict:
    codes = d.wait_exited()
    rep = d.report()
    assert rep.returncode == 0, rep.stderr[-3000:]
    return codes, json.loads((d.run_dir / "metrics.json").read_text())


def test_follower_cut_off_the_network_stops_safely_and_recovers(started):
    def attempt(k):
        d = started(duration=FAULT_RUN_S)
        try:
            _wait_sim_time(d, 8.0)
            net = f"{d.name}_follower_net"
            follower = d.container("follower")
            t_cut = time.time_ns()
            d.docker("network", "disconnect", net, follower)
            _wait_both_stopped(d, t_cut)    # the cut lasts until it has done its work
            d.docker("network", "connect", net, follower)
            codes, m = _finish(d)
            assert codes == {"netem": 0, "leader": 0, "follower": 0}, codes
            sv = system.spec(scenario.load(ROOT / SCENARIO), CASE, SCHEME, None, None).scenario.supervision
            events = {site: _transitions(m, site) for site in ("leader", "follower")}
            for site, ev in events.items():
                stops = [e for e in ev if e["to"] == "safe_stop"]
                assert stops, (site, ev)
                assert "ok" in [e["to"] for e in ev[ev.index(stops[0]):]], (site, ev)   # recovered
            # The follower stopped within stop_after of the last sample it received, plus one exchange
            # period (simulation time is wall time here; the cut's own moment depends on docker's latency).
            from teleop.results import trajectory
            from teleop.schemes.paper import B as PAPER

            lines = [json.loads(x) for x in (d.run_dir / "follower" / "events.jsonl").read_text().splitlines()]
            stop = next(e for e in lines if e["to"] == "safe_stop" and e["wall_ns"] > t_cut)
            rows = np.fromfile(d.run_dir / "follower" / "rows.f64").reshape(-1, trajectory.width(PAPER, "follower"))
            age = trajectory.split(rows, trajectory.columns(PAPER, "follower"))["age2"]
            period = 1e-3
            j_stop = int(round(stop["t"] / period))
            held = np.arange(len(age)) - np.rint(age / period)
            t_last = (np.flatnonzero(np.diff(held[:j_stop]) != 0)[-1] + 1) * period
            assert stop["t"] - t_last <= sv.stop_after_s + period + 1e-9, (stop, t_last)
        finally:
            d.down()   # before another attempt, if any

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_proxy_killed_both_sites_stop_safely_and_recover_when_it_is_started_again(started):
    def attempt(k):
        d = started(duration=FAULT_RUN_S)
        try:
            _wait_sim_time(d, 8.0)
            netem = d.container("netem")
            t_kill = time.time_ns()
            d.docker("kill", netem)
            _wait_both_stopped(d, t_kill)   # the proxy stays down until both sites have stopped
            d.docker("start", netem)
            codes, m = _finish(d)
            assert codes == {"netem": 0, "leader": 0, "follower": 0}, codes
            for site in ("leader", "follower"):
                ev = _transitions(m, site)
                stops = [e for e in ev if e["to"] == "safe_stop" and e["reason"] in ("remote_gone", "timeout")]
                assert stops, (site, ev)
                assert ("ok", "healthy") in [(e["to"], e["reason"]) for e in ev[ev.index(stops[0]):]], (site, ev)
            parts = pq.read_table(d.run_dir / "netem" / messagelog.PARQUET, columns=["part"])["part"].to_pylist()
            assert set(parts) == {0, 1}   # the proxy's log before its restart and after it, in one table
        finally:
            d.down()   # before another attempt, if any

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_make_compose_runs_secured_on_a_fresh_clone(image, tmp_path, timings):
    """`make compose` itself, as the README shows it (shortened by TELEOP_DURATION): it issues the
    certificate bundles (`teleop certs DIR --bundles`), runs the deployment secured and exits 0."""
    import os
    import subprocess
    import sys

    venv = Path(sys.prefix)
    stamp = venv / ".installed"   # this interpreter is installed already: make need not reinstall it
    if not stamp.exists() or stamp.stat().st_mtime < (ROOT / "pyproject.toml").stat().st_mtime:
        stamp.touch()
    run_dir, cert_dir = tmp_path / "compose", tmp_path / "certs"
    t0 = time.monotonic()
    proc = subprocess.run(["make", "compose", f"VENV={venv}", f"STAMP={stamp}", f"COMPOSE_DIR={run_dir}",
                           f"COMPOSE_CERTS={cert_dir}", "TELEOP_DURATION=5"], cwd=ROOT, capture_output=True,
                          text=True, timeout=900, env={**os.environ, "TELEOP_IMAGE": image,
                                                       "COMPOSE_PROJECT_NAME": f"teleop-make-{os.getpid()}"})
    timings("make compose, 5 s", time.monotonic() - t0)
    assert proc.returncode == 0, f"{proc.stdout[-2000:]}\n{proc.stderr[-3000:]}"
    for name in ("netem", "leader", "follower", "operator"):
        assert (cert_dir / name / f"{name}-key.pem").stat().st_mode & 0o077 == 0
    m = json.loads((run_dir / "metrics.json").read_text())
    assert (m["case"], m["clock"], m["duration"]) == (CASE, "realtime", 5.0)
    assert all(m["processes"][s]["outcome"] == "completed" for s in ("leader", "follower")), m["processes"]
