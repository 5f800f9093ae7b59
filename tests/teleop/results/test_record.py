"""Record levels: each keeps what it says and nothing more, every level the same metrics, and an
unknown level a one-line error."""

from pathlib import Path

import numpy as np
import pytest
import rrd_read

from leader_site.__main__ import main as leader_main
from teleop import recording
from teleop.apps.cli import main
from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.recording import entities
from teleop.results import record, trajectory
from teleop.runners import inprocess as runner

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"
PER_TICK = {".npz", ".rrd", ".png", ".parquet", ".csv", ".f64", ".i64"}


@pytest.fixture(scope="module")
def ref():
    return runner.simulate(system.spec(scenario.load(SCENARIO), "s2", "B", 3, 2.0))


def _launch(out: Path, level: str, **kw) -> dict:
    rs = system.spec(scenario.load(SCENARIO), "s2", "B", 3, 2.0)
    return launch(rs, SCENARIO, [], "lockstep", out, direct=False, force=False, progress=False, level=level, **kw)


def _same_metrics(m: dict, ref) -> None:
    for key, value in ref.metrics.items():
        if key != "link":
            assert m[key] == value, key


def test_summary_keeps_the_metrics_and_events_only(tmp_path, ref):
    out = tmp_path / "run"
    m = _launch(out, "summary")
    _same_metrics(m, ref)   # from every tick, as at full
    kept = {p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file() and p.parent.name != "certs"}
    assert kept == {"metrics.json", "link.json", "netem/stderr.log", "netem/rejected.json", "netem/meta.json",
                    "netem/epochs.jsonl", "netem/clock.json",
                    *(f"{site}/{name}" for site in ("leader", "follower") for name in ("events.jsonl", "meta.json",
                                                                                        "stderr.log"))}


def test_control_keeps_the_control_signals_at_100_hz(tmp_path, ref):
    out = tmp_path / "run"
    m = _launch(out, "control", keep_raw=True)
    _same_metrics(m, ref)
    every = record.stride("control", ref.spec.period_ns)
    assert every == 10
    traj = np.load(out / "trajectory.npz")
    assert traj.files[0] == "t" and set(traj.files) == {"t", *record.CONTROL_SIGNALS}
    for name in traj.files:
        np.testing.assert_array_equal(traj[name], ref.trajectory[name][::every], err_msg=name)
    assert all((out / name).exists() for name in ("evolution.png", "path.png", "link.png"))
    # The recording: each site's rows at 100 Hz (its parts kept: keep_raw); the proxy records nothing.
    assert (out / "leader" / recording.FILE_NAME).exists() and not (out / "netem" / recording.FILE_NAME).exists()
    ids, series = rrd_read.read_scalars(out / recording.FILE_NAME)
    n = len(ref.trajectory["t"])
    for site in ("leader", "follower"):
        t_ns, values = series[entities.path(site)]
        np.testing.assert_array_equal(t_ns, np.arange(0, n, every) * ref.spec.period_ns)
        q = trajectory.columns(ref.spec.laws, site)[0]   # the state: the row's first columns
        np.testing.assert_array_equal(values[:, :q[1]], ref.trajectory[q[0]][::every].reshape(-1, q[1]))
    assert not any(p.startswith("/netem/") for p in rrd_read.entity_paths(out / recording.FILE_NAME))


def test_an_unknown_record_level_is_a_one_line_error(tmp_path, capsys):
    assert main(["launch", str(SCENARIO), "--duration", "1", "--record", "most", "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "teleop launch: error: --record 'most': not a record level (full, control or summary)"
    assert not (tmp_path / "r").exists()
    assert leader_main(["--scenario", str(SCENARIO), "--run-id", "r1", "--out", str(tmp_path / "s"), "--insecure",
                        "--record", "most"]) == 2
    assert capsys.readouterr().err.strip() == "leader: error: --record 'most': not a record level (full, control or summary)"
