"""`teleop assemble DIR`: a run whose processes ran elsewhere, assembled from their outputs alone,
equals what the launcher assembles from the same outputs."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from teleop.apps.cli import main
from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.results import sitefiles

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"
RESULTS = ("metrics.json", "trajectory.npz", "evolution.png", "weights.png", "path.png")


@pytest.fixture(scope="module")
def launched(tmp_path_factory):
    """A short lockstep launch that keeps its processes' raw outputs: its metrics, and its directory."""
    out = tmp_path_factory.mktemp("assemble") / "run"
    rs = system.spec(scenario.load(SCENARIO), "s2", "B", 3, 2.0)
    return launch(rs, SCENARIO, [], "lockstep", out, direct=False, force=False, progress=False, keep_raw=True), out


def _outputs_only(launched_dir: Path, dest: Path) -> Path:
    """The processes' outputs, as three containers would leave them: no assembled results."""
    shutil.copytree(launched_dir, dest)
    for name in RESULTS:
        (dest / name).unlink()
    return dest


def test_assemble_equals_the_launcher(launched, tmp_path):
    m_launch, out = launched
    run = _outputs_only(out, tmp_path / "run")
    assert main(["assemble", str(run)]) == 0
    m = json.loads((run / "metrics.json").read_text())
    assert set(m) == set(m_launch)
    for key in m_launch:
        if key not in ("wall_s", "processes"):
            assert m[key] == m_launch[key], key
    assert m["wall_s"] is None
    assert m["processes"]["leader"] == {"exit": None, "cpu_s": None, "max_rss_mb": None, "outcome": "completed"}
    assert set(m["processes"]) == {"netem", "leader", "follower"}
    a, b = np.load(run / "trajectory.npz"), np.load(out / "trajectory.npz")
    assert a.files == b.files and all(np.array_equal(a[k], b[k], equal_nan=True) for k in a.files)
    assert all((run / name).exists() for name in RESULTS)
    # The log and the sites' records are kept as Parquet; the rows stay, and assembling again
    # from the converted files gives the same run.
    assert (run / "netem" / "messages.parquet").exists() and not list(run.glob("netem/*.csv"))
    assert not list(run.glob("*/arrivals.i64")) and not list(run.glob("*/timing.f64"))
    assert len(list(run.glob("*/rows.f64"))) == 2
    assert main(["assemble", str(run)]) == 0
    again = json.loads((run / "metrics.json").read_text())
    assert again == m


def test_a_launch_keeps_one_copy_and_refuses_to_be_assembled_again(tmp_path, capsys):
    """By default the merged recording and trajectory.npz replace the processes' parts and rows."""
    out = tmp_path / "run"
    launch(system.spec(scenario.load(SCENARIO), "s2", "B", 3, 0.5), SCENARIO, [], "lockstep", out, direct=False,
           force=False, progress=False)
    assert not list(out.glob("*/rows.f64")) and not list(out.glob("*/recording.rrd"))
    assert not list(out.glob("*/arrivals.i64")) and not list(out.glob("*/timing.f64"))
    for site in ("leader", "follower"):   # the sites' arrivals kept as Parquet, every message received
        arrivals = sitefiles.arrivals(out / site)
        assert (out / site / "arrivals.parquet").exists() and len(arrivals) > 0
        assert arrivals[:, 0].tolist() == list(range(len(arrivals)))   # seq: lockstep, nothing lost
    assert (out / "recording.rrd").exists() and (out / "trajectory.npz").exists()
    assert main(["assemble", str(out)]) == 2
    assert "no rows.f64 in leader and follower (teleop launch assembled it" in capsys.readouterr().err


def test_an_incomplete_run_is_assembled_but_fails(launched, tmp_path, capsys):
    run = _outputs_only(launched[1], tmp_path / "run")
    meta = json.loads((run / "follower" / "meta.json").read_text())
    (run / "follower" / "meta.json").write_text(json.dumps({**meta, "outcome": "terminated"}))
    assert main(["assemble", str(run)]) == 1
    assert "incomplete run: follower: terminated" in capsys.readouterr().err
    assert (run / "metrics.json").exists()


def test_sites_of_different_runs_are_refused(launched, tmp_path, capsys):
    run = _outputs_only(launched[1], tmp_path / "run")
    meta = json.loads((run / "leader" / "meta.json").read_text())
    (run / "leader" / "meta.json").write_text(json.dumps({**meta, "spec": {**meta["spec"], "case": "s3"}}))
    assert main(["assemble", str(run)]) == 2
    assert "the sites ran different runs: spec" in capsys.readouterr().err
    assert not (run / "metrics.json").exists()


def test_a_missing_site_is_named(tmp_path, capsys):
    (tmp_path / "leader").mkdir()
    assert main(["assemble", str(tmp_path)]) == 2
    assert "leader/meta.json" in capsys.readouterr().err
