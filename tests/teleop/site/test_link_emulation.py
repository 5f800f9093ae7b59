"""The emulated link end to end: a measured-looking trace that breaks Assumption 3 and every
impairment, in lockstep (equal to `teleop simulate` bit for bit) and in real time (completes,
reports, and takes a `teleop netem set --run DIR` while it runs)."""

import csv
import json
import threading
import time
from pathlib import Path

import host
import waits
import numpy as np
import pyarrow.parquet as pq
import pytest

from netem import messagelog
from teleop.apps.cli import main
from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.results import trajectory
from teleop.runners import inprocess as runner
from teleop.schemes.paper import B as PAPER  # the layout of the paper's scheme (these runs')

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
ALL = "jitter=normal:sigma=0.004,corr=0.2;reorder=true;duplicate=0.02;corrupt=0.01;rate=1000,queue=20;slot=1,4"


def _trace(path: Path) -> Path:
    """A one-way delay log as a 5G campaign gives it: 50 Hz, 7–150 ms, 30 ms jumps, an id column."""
    rng = np.random.default_rng(5)
    d = np.clip(60 + np.cumsum(rng.choice([-30, 0, 30], 400)), 7, 150)
    with open(path, "w") as fh:
        fh.write("time_ms\towd_ms\tpacket_id\n")
        for k, v in enumerate(d):
            fh.write(f"{1000 + 20 * k}\t{v}\t0x{k:04x}\n")
    return path


def test_trace_breaking_assumption3_and_every_impairment_lockstep_equals_simulate(tmp_path, same_trajectory):
    path = SCENARIOS / "test_b.toml"
    trace = _trace(tmp_path / "owd.tsv")
    link = f"trace:{trace},time=time_ms,delay=owd_ms,unit=ms;{ALL}"
    ov = [f"delay.d1={link}", f"delay.d2={link}"]
    rs = system.spec(scenario.load(path, ov), "s2", "B", 1, 4.0)
    m = launch(rs, path, ov, "lockstep", tmp_path / "run", direct=False, force=False, progress=False,
               run_id="emul-1")
    ref = runner.simulate(rs, "emul-1")
    same_trajectory(dict(np.load(tmp_path / "run" / "trajectory.npz")), ref.trajectory)
    for d in ("d1", "d2"):
        a3 = m["link"][d]["assumption3"]
        assert not a3["holds"] and a3["max_rate"] > 1.0 and a3["first_violation_t_s"] is not None
        assert m["link"][d]["realised"] == ref.metrics["link"][d]["realised"], d
        counts = m["link"][d]["realised"]["counts"]
        assert counts["corrupted"] > 0 and counts["duplicated"] > 0 and counts["reordered"] > 0, counts
    assert (tmp_path / "run" / "link.png").stat().st_size > 0
    assert (tmp_path / "run" / "link.json").stat().st_mode & 0o077 == 0   # owner only
    # The first violation is where the trace first jumps faster than μ.
    t = np.arange(400) * 0.020
    d = np.array([float(r[1]) for r in csv.reader(open(trace), delimiter="\t") if r[0] != "time_ms"]) * 1e-3
    first = t[:-1][np.abs(np.diff(d) / np.diff(t)) > rs.scenario.delay.mu][0]
    assert m["link"]["d1"]["assumption3"]["first_violation_t_s"] == pytest.approx(first)
    rc = main(["simulate", str(path), "--set", f"delay.d1={link}", "--strict", "--duration", "1",
               "--out", str(tmp_path / "strict")])
    assert rc == 2 and not (tmp_path / "strict").exists()


def test_receiver_never_moves_back_under_reorder_and_duplicates():
    ov = ["delay.d2=constant:0.1;jitter=uniform:sigma=0.05;reorder=true;duplicate=0.2"]
    rs = system.spec(scenario.load(SCENARIOS / "test_b.toml", ov), "s2", "B", 1, 3.0)
    res = runner.simulate(rs)
    tr = res.trajectory
    held_t = tr["t"] - tr["age2"].ravel()
    ok = np.isfinite(held_t)
    assert np.all(np.diff(held_t[ok]) >= -1e-12)
    assert res.metrics["link"]["d2"]["realised"]["counts"]["reordered"] > 100


def test_realtime_run_with_impairments_reports_and_takes_netem_set_run(tmp_path, capsys):
    path = SCENARIOS / "test_b.toml"
    link = "constant:0.1;jitter=normal:sigma=0.005;duplicate=0.02;corrupt=0.01;rate=2000,queue=100"
    ov = [f"delay.d1={link}", f"delay.d2={link}"]
    rs = system.spec(scenario.load(path, ov), "s2", "B", 1, 8.0)

    def attempt(k):
        out = tmp_path / f"run{k}"
        result, errors = {}, []

        def run():
            try:
                result["m"] = launch(rs, path, ov, "realtime", out, direct=False, force=False, progress=False,
                                     run_id=f"emul-rt-{k}")
            except BaseException as exc:   # the launch's own error, raised in the test below
                errors.append(exc)

        th = threading.Thread(target=run)
        th.start()

        def follower_recorded_s():   # in the launcher's staging directory
            stage = next(tmp_path.glob(f".{out.name}.partial-*"), None)
            return waits.recorded_s(stage / "follower" / "rows.f64", trajectory.width(PAPER, "follower")) \
                if stage else 0.0

        # Well under way (the follower has recorded 2 s of its 8): the change lands mid-run.
        waits.until(lambda: follower_recorded_s() >= 2.0 or not th.is_alive(), 60, "the follower recording 2 s")
        assert th.is_alive(), f"the launch ended before the change: {errors or result}"
        rc = main(["netem", "set", "--run", str(out), "--direction", "d2", "constant:0.05"])
        th.join(120)
        assert not th.is_alive(), "the launch did not end within 120 s"
        if errors:
            raise errors[0]
        assert rc == 0, capsys.readouterr().err
        m = result["m"]
        log = pq.read_table(out / "netem" / messagelog.PARQUET).to_pylist()   # the documented reader
        epochs = [r["epoch"] for r in log if r["direction"] == "d2"]
        assert epochs[0] == 0 and epochs[-1] == 1
        for d in ("d1", "d2"):
            r = m["link"][d]["realised"]
            assert r["counts"]["corrupted"] > 0 and r["counts"]["sent"] > 0.9 * rs.n_ticks, r   # a real-time link drops rather than block
            # Real time adds the loop's latency to what was imposed: close, not equal.
            assert abs(r["achieved_delay_ms"]["p50"] - r["imposed_delay_ms"]["p50"]) < 5.0, r
        assert json.loads((out / "link.json").read_text())["run_id"] == f"emul-rt-{k}"

    host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_launch_prints_how_to_reach_its_proxy_and_run_dir_errors_are_one_line(tmp_path, capsys):
    out = tmp_path / "ls"
    assert main(["launch", str(SCENARIOS / "test_b.toml"), "--clock", "lockstep", "--duration", "0.5",
                 "--run-id", "printed-1", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    info = json.loads((out / "link.json").read_text())
    assert info["run_id"] == "printed-1" and info["certs"] == "certs"   # secured by default: the run's own
    assert f"run printed-1, router {info['endpoint']}" in err
    assert f"teleop netem set --run {out} --direction both" in err
    assert main(["netem", "get", "--run", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no link.json" in err, err
