"""Rerun recordings: one recording per run, the values of the run, complete after SIGTERM,
readable after SIGKILL, and never a stalled run because a viewer is missing."""

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import rrd_read
import waits

from leader_site import kinematics
from netem import messagelog
from teleop import recording
from teleop.apps.cli import main as teleop_main
from teleop.apps.launch import free_port
from teleop.recording import entities
from teleop.results import trajectory
from teleop.schemes.paper import B as PAPER  # the layout of the paper's scheme (these runs')

ROOT = Path(__file__).resolve().parents[3]
SCENARIO = ROOT / "scenarios" / "test_b.toml"
RUN = [str(SCENARIO), "--case", "s2", "--scheme", "B", "--duration", "2"]   # the `launched` fixture's run


def _parse(*argv: str) -> recording.RerunSink:
    p = argparse.ArgumentParser()
    recording.add_rerun_args(p, default="save")
    return p.parse_args(list(argv)).rerun


def test_flag_parses_every_sink_and_refuses_nonsense():
    assert _parse() == recording.RerunSink("save")
    assert _parse("--rerun", "off") == recording.RerunSink("off")
    assert _parse("--rerun", "connect") == recording.RerunSink("connect", recording.DEFAULT_URL)
    url = "rerun+http://10.0.0.7:9000/proxy"
    assert _parse("--rerun", "connect", url) == recording.RerunSink("connect", url)
    assert _parse("--rerun", "connect", url).argv() == ["--rerun", "connect", url]
    for bad in (["--rerun", "record"], ["--rerun", "save", "x.rrd"], ["--rerun", "connect", "http://x/proxy"]):
        with pytest.raises(SystemExit):
            _parse(*bad)


def test_launch_merges_one_recording_whose_series_are_the_run(launched):
    out = launched
    merged = out / recording.FILE_NAME
    for name in ("leader", "follower", "netem"):   # merged, the parts are removed: one copy
        assert not (out / name / recording.FILE_NAME).exists(), name
    ids, series = rrd_read.read_scalars(merged)
    assert ids == [launched.name]   # the run id
    paths = rrd_read.entity_paths(merged)
    for root in ("/leader/", "/follower/", "/netem/"):
        assert any(p.startswith(root) for p in paths), root
    traj = dict(np.load(out / "trajectory.npz"))
    n = len(traj["t"])
    for site, columns in ((site, trajectory.columns(PAPER, site)) for site in ("leader", "follower")):
        where = entities.series_of(site, columns)
        assert set(where) == {name for name, _ in columns}
        for name, width in columns:
            path, cols = where[name]
            t_ns, values = series[path]
            np.testing.assert_array_equal(t_ns[:n], np.arange(n) * 1_000_000, err_msg=name)
            np.testing.assert_array_equal(values[:n, cols], traj[name].reshape(n, width), err_msg=name)
    # One entity per site: the row, then the derived series of the coordination plots: k_g q_m,
    # drawn against the z_s the leader used (used1's first series), which is what makes e_m (8).
    assert {p for p in series if p.startswith(("/leader/", "/follower/"))} == {entities.path("leader"), entities.path("follower")}
    _, leader = series[entities.path("leader")]
    width = trajectory.width(PAPER, "leader")
    assert leader.shape[1] == width + len(entities.DERIVED["leader"])
    used = entities.series_names("leader", trajectory.columns(PAPER, "leader")).index(entities.COORDINATION_USED[0])
    np.testing.assert_allclose(leader[:n, used:used + 2] - leader[:n, width:width + 2], traj["e_m"], atol=1e-12)
    # The proxy: every message it logged (launch keeps the log as Parquet), with the same send time and imposed delay.
    logged = pq.read_table(out / "netem" / messagelog.PARQUET).to_pylist()
    assert not list((out / "netem").glob("*.csv"))   # one copy
    for d in ("d1", "d2"):
        mine = sorted((r["send_t_ns"], r["release_ns"] - r["send_t_ns"]) for r in logged if r["direction"] == d)
        t_ns, values = series[entities.netem_path(d)]
        assert len(mine) > 0 and values.shape[1] == len(entities.NETEM_LOCKSTEP_SERIES)   # achieved: real time only
        np.testing.assert_array_equal(t_ns, [m[0] for m in mine])
        np.testing.assert_allclose(values[:, 0], [m[1] * 1e-9 for m in mine], rtol=1e-12)   # imposed
        np.testing.assert_array_equal(values[:, 1], 0)   # dropped so far: this run drops nothing


def test_the_coordination_plots_show_the_paper_s_comparison():
    """Leader: q_m, k_g q_m and the z_s(t − d1) its controller used (used1's first series, not a
    copy); follower: z_s, v_s and k_g q_m(t − d2)."""
    from teleop.recording.blueprint import COORDINATION, picked

    shown = {site: [s.name for s in picked(entities.series(site, trajectory.columns(PAPER, site)), COORDINATION[site])]
             for site in ("leader", "follower")}
    assert shown["leader"] == ["q_m 1", "q_m 2", "z_s(t−d1) 1", "z_s(t−d1) 2", "k_g q_m 1", "k_g q_m 2"]
    assert shown["follower"] == ["v_s v", "v_s ω", "z_s v", "z_s ω", "k_g q_m(t−d2) v", "k_g q_m(t−d2) ω"]


def test_the_proxy_records_the_achieved_delay_of_what_it_forwarded_in_real_time(tmp_path):
    """One entity per direction: imposed delay, drops so far, achieved delay (NaN if dropped)."""
    rec = recording.open_recording(recording.RerunSink("save"), "rec-n", tmp_path, "netem")
    log = recording.NetemLog(rec, realtime=True)
    # (send time, send wall, release, forward wall, dropped): forwarded 30 ms late, lost, 50 ms late
    log.message("d1", 0, 1_000, 20_000_000, 1_000 + 30_000_000, False)
    log.message("d1", 1_000_000, 2_000, 21_000_000, None, True)
    log.message("d1", 2_000_000, 3_000, 22_000_000, 3_000 + 50_000_000, False)
    log.close()
    _, series = rrd_read.read_scalars(tmp_path / recording.FILE_NAME)
    t_ns, values = series[entities.netem_path("d1")]
    assert t_ns.tolist() == [0, 1_000_000, 2_000_000] and values.shape == (3, len(entities.NETEM_SERIES))
    np.testing.assert_allclose(values[:, 0], [0.02, 0.02, 0.02], rtol=1e-12)   # imposed
    assert values[:, 1].tolist() == [0, 1, 1]                                    # dropped so far
    np.testing.assert_allclose(values[:, 2], [0.03, np.nan, 0.05], rtol=1e-12)   # achieved


def test_simulate_records_the_same_series_as_the_networked_run(tmp_path, launched):
    """The in-process run and the lockstep run are equal bit for bit, and so are their recordings."""
    assert teleop_main(["simulate", *RUN, "--out", str(tmp_path / "sim"), "--rerun", "save"]) == 0
    _, sim = rrd_read.read_scalars(tmp_path / "sim" / recording.FILE_NAME)
    _, net = rrd_read.read_scalars(launched / recording.FILE_NAME)
    # simulate adds the link's imposed and achieved delays (/link/<d>/delay); the networked run has the proxy's.
    assert {entities.link_path("d1"), entities.link_path("d2")} <= set(sim)
    sim = {e: v for e, v in sim.items() if not e.startswith("/link/")}
    assert set(sim) == {e for e in net if not e.startswith("/netem/")}
    for entity in sim:
        np.testing.assert_array_equal(sim[entity][1], net[entity][1], err_msg=entity)


def _start(name: str, args: list[str], out: Path, common: list[str]) -> subprocess.Popen:
    out.mkdir(parents=True)
    return subprocess.Popen([sys.executable, *args, *common, "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=open(out / "stderr.log", "wb"), start_new_session=True)


def _rows(path: Path, width: int) -> int:
    return path.stat().st_size // (8 * width) if path.exists() else 0


def test_sigterm_leaves_complete_recordings_and_sigkill_readable_ones(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    common = ["--scenario", str(SCENARIO), "--case", "s2", "--scheme", "B", "--duration", "60",
              "--run-id", "rec-b", "--clock", "lockstep", "--rerun", "save", "--insecure"]
    procs = {"netem": _start("netem", ["-m", "netem", "--listen", endpoint], tmp_path / "netem", common)}
    for site in ("leader", "follower"):
        procs[site] = _start(site, [f"-m", f"{site}_site", "--connect", endpoint], tmp_path / site, common)
    try:
        waits.until(lambda: _rows(tmp_path / "follower" / "rows.f64", trajectory.width(PAPER, "follower")) >= 2500, 60,
                    "the follower recording 2500 ticks", procs=procs.values())
        procs["follower"].send_signal(signal.SIGKILL)
        procs["leader"].send_signal(signal.SIGTERM)
        procs["netem"].send_signal(signal.SIGTERM)
        for name in ("leader", "netem", "follower"):
            procs[name].wait(timeout=15)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
    # SIGTERM: the file is complete (footer), and holds every row the site wrote.
    leader = tmp_path / "leader" / recording.FILE_NAME
    assert rrd_read.has_footer(leader)
    meta = json.loads((tmp_path / "leader" / "meta.json").read_text())
    assert meta["outcome"] == "terminated"
    _, series = rrd_read.read_scalars(leader)
    assert len(series[entities.path("leader")][0]) == meta["rows"] == _rows(tmp_path / "leader" / "rows.f64",
                                                                            trajectory.width(PAPER, "leader"))
    assert rrd_read.has_footer(tmp_path / "netem" / recording.FILE_NAME)
    # SIGKILL: no footer, but every block handed over before the kill is there, read as the
    # launcher's merge reads it (`rerun rrd optimize` stops at a frame the kill cut; Python's
    # RrdReader refuses such a file). The same file with its last frame cut on purpose, so that
    # case is tested on every run, not only when the kill lands mid-write.
    follower = tmp_path / "follower" / recording.FILE_NAME
    assert not rrd_read.has_footer(follower)
    torn = tmp_path / "torn.rrd"
    torn.write_bytes(follower.read_bytes()[:-100])
    for i, killed in enumerate((follower, torn)):
        merged = tmp_path / f"merged{i}.rrd"
        assert recording.merge([killed], merged), killed
        _, series = rrd_read.read_scalars(merged)
        assert len(series[entities.path("follower")][0]) >= 1000


def test_unreachable_viewer_falls_back_to_saving_without_delaying_the_run(tmp_path, capsys):
    """A process whose viewer is gone saves instead, at once; a command asked to connect to a
    viewer that is not there is refused before any work (a user mistake: exit 2, one line)."""
    dead = f"rerun+http://127.0.0.1:{free_port()}/proxy"
    recording.open_recording(recording.RerunSink("save"), "warm", tmp_path / "warm", "test").close()  # the import
    t0 = time.perf_counter()
    rec = recording.open_recording(recording.RerunSink("connect", dead), "rec-c", tmp_path / "one", "test")
    assert time.perf_counter() - t0 < 1.0
    assert rec is not None and rec.path == tmp_path / "one" / recording.FILE_NAME
    rec.event(0.0, None, "leader", "hello")
    rec.close()
    assert rrd_read.has_footer(rec.path)
    assert "no Rerun viewer at" in capsys.readouterr().err
    for command in ("launch", "simulate"):
        t0 = time.perf_counter()
        assert teleop_main([command, *RUN, "--out", str(tmp_path / command), "--rerun", "connect", dead]) == 2
        assert time.perf_counter() - t0 < 5.0
        err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "compiling the kernels" not in ln]
        assert len(err) == 1 and "no viewer listening" in err[0] and dead in err[0], err
        assert not (tmp_path / command).exists()


def test_a_site_s_link_events_reach_the_recording_a_tick_later(tmp_path):
    """A link-state change is written to events.jsonl at once and queued for the recording, which
    a later tick sends (a chunk costs a tick ~0.4 ms: not the tick of the change)."""
    from teleop.config import scenario, system
    from teleop.site import outputs, sites

    rs = system.spec(scenario.load(SCENARIO), "s2", "B")
    rec = recording.open_recording(recording.RerunSink("save"), "events", tmp_path, "follower")
    log = recording.SiteLog(rec, "follower", sites.Follower(rs).columns, recording.Geometry.of(rs), rs.period_ns)
    events = outputs.Events(tmp_path / "events.jsonl", "follower")
    events.rerun = log
    sent = []
    rec.link_event = lambda e, send=rec.link_event: (sent.append(e["to"]), send(e))[1]
    for t, to in ((1.25, 1), (1.5, 0), (2.0, 2)):   # ok -> bridging -> ok -> safe_stop
        events.add(t, np.array([1.0, {1: 0, 0: 1, 2: 0}[to], to, 0.0]))
    assert sent == [] and len((tmp_path / "events.jsonl").read_text().splitlines()) == 3
    log.step()
    assert sent == ["bridging"]   # one per tick
    log.step()
    assert sent == ["bridging", "ok"]
    rec.close()                   # sends what is still queued
    events.close()
    lines = rrd_read.texts(tmp_path / recording.FILE_NAME)["/follower/events"]
    assert [(t, level) for t, _, level in lines] == [(1_250_000_000, "INFO"), (1_500_000_000, "INFO"),
                                                     (2_000_000_000, "WARN")]
    assert [text.split(" (")[0] for _, text, _ in lines] == ["link ok → bridging", "link bridging → ok",
                                                             "link ok → safe_stop"]


def test_spawn_without_a_display_saves_instead(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rec = recording.open_recording(recording.RerunSink("spawn"), "rec-d", tmp_path, "test")
    assert rec is not None and rec.path == tmp_path / recording.FILE_NAME
    rec.close()
    assert "needs a display" in capsys.readouterr().err


def test_arm_drawing_follows_the_inertia_of_36():
    """The drawn arm is the one (36) describes: q = 0 hangs link 2 straight down under the end of
    link 1, q2 = π/2 swings it horizontal, across link 1."""
    p = kinematics.arm_points(np.array([[0.0, 0.0], [np.pi / 2, np.pi / 2]]), 0.2, 0.1)
    np.testing.assert_allclose(p[0], [[0, 0, 0], [0.2, 0, 0], [0.2, 0, -0.1]], atol=1e-12)
    np.testing.assert_allclose(p[1], [[0, 0, 0], [0, 0.2, 0], [-0.1, 0.2, 0]], atol=1e-12)
    # Kinetic energy of a point mass at the centre of link 2, against (36)'s M(q) terms θ2 sin² q2, θ3 cos q2.
    rng = np.random.default_rng(3)
    L1, l2, h = 0.2, 0.1, 1e-6
    for q, qd in zip(rng.uniform(-3, 3, (5, 2)), rng.uniform(-2, 2, (5, 2))):
        v = (kinematics.arm_points((q + h * qd)[None], L1, l2)[0, 2] - kinematics.arm_points((q - h * qd)[None], L1, l2)[0, 2]) / (2 * h)
        M = np.array([[L1**2 + l2**2 * np.sin(q[1]) ** 2, L1 * l2 * np.cos(q[1])], [L1 * l2 * np.cos(q[1]), l2**2]])
        np.testing.assert_allclose(v @ v, qd @ M @ qd, rtol=1e-6)


def test_a_saved_decimated_record_sends_its_rows_in_chunks_of_a_thousand(tmp_path):
    """The file keeps an index entry per chunk for its footer: at a decimated level (one row in
    ten) a saved site sends its blocks' rows together, SAVED_CHUNK_ROWS at a time, so an hour's
    site does not grow with its blocks; every row still reaches the file, in order."""
    from rerun.chunk import RrdReader

    from teleop.config import scenario, system
    from teleop.recording import sitelog
    from teleop.site import sites

    rs = system.spec(scenario.load(SCENARIO), "s2", "B")
    spec = sites.Follower(rs).columns
    width = sum(w for _, w in spec)
    rec = recording.open_recording(recording.RerunSink("save"), "chunks", tmp_path, "follower")
    log = recording.SiteLog(rec, "follower", spec, recording.Geometry.of(rs), rs.period_ns, stride=10)
    block = 1000
    for k in range(25):   # 25 blocks of 1000 ticks: 2500 rows at the stride
        log.rows(k * block, np.full((block, width), float(k)))
        log.step()
    rec.close()
    path = tmp_path / recording.FILE_NAME
    sizes = [chunk.to_record_batch().num_rows for chunk in RrdReader(path).stream()
             if chunk.entity_path == entities.path("follower")]
    assert sizes == [sitelog.SAVED_CHUNK_ROWS, sitelog.SAVED_CHUNK_ROWS, 500]
    t, v = rrd_read.read_scalars(path)[1][entities.path("follower")]
    assert np.array_equal(t, np.arange(0, 25 * block, 10) * rs.period_ns)
    assert np.array_equal(v[:, 0], np.repeat(np.arange(25.0), 100))
