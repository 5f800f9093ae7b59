"""Studies on Dask: the table a LocalCluster writes equals `teleop simulate` of every run bit for
bit; a scheduler and two workers started as separate processes give the same table; a study
killed half-way is finished by --resume without running anything twice; a failing run is a row
with its error; an unreachable scheduler is one line and exit 2; the issue's smallest study file
works as written."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from cluster import dask_cluster

from teleop.apps.cli import main
from teleop.apps.launch import free_port
from teleop.studies import engine, spec, table

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"
SMALL = f"""[study]
name = "small"
scenario = "{TEST_B}"
duration_s = 5
metrics = ["rms_e_w", "rms_qdot_m", "rms_e_v", "path_length_m"]

[axes]
case = ["s0", "s1", "s2"]
scheme = ["A", "B"]
seed = [1, 2]
"""
# The smallest study file, as written (its scenario path is relative to the repository).
SMALLEST = """[study]
scenario = "scenarios/test_b.toml"
duration_s = 5
metrics = ["rms_e_w", "rms_qdot_m", "path_length_m"]

[axes]                       # the full product of the axes is run
case = ["s1", "s2"]
scheme = ["A", "B"]
"link.loss_d2" = ["none", "bernoulli:p=0.05"]
seed = [1, 2]
"""
RUN_ONLY = ("wall_s", "worker")   # what differs between two executions of the same run


def _bin(name: str) -> str:
    return str(Path(sys.executable).parent / name)


def _comparable(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k not in RUN_ONLY} for r in rows]


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small study (3 cases × 2 schemes × 2 seeds, 5 s runs) on a LocalCluster of 2 workers."""
    tmp = tmp_path_factory.mktemp("study")
    path = tmp / "small.toml"
    path.write_text(SMALL)
    out = tmp / "local"
    assert main(["study", str(path), "--out", str(out), "--workers", "2"]) == 0
    return path, out, table.read(out / table.RESULTS)


def test_local_cluster_table_equals_teleop_simulate_bit_for_bit(small, tmp_path):
    path, out, rows = small
    assert len(rows) == 12 and [r["run"] for r in rows] == list(range(12))
    assert {p.name for p in out.iterdir()} >= {"results.parquet", "study.json", "study.png", "summary.md",
                                               "rms_e_w.png", "rms_qdot_m.png", "rms_e_v.png", "path_length_m.png"}
    assert not (out / "parts").exists()   # compacted at the end
    assert len({r["worker"] for r in rows}) == 2   # both workers took runs
    for r in rows:
        assert r["error"] is None and r["wall_s"] > 0
        run = tmp_path / f"run{r['run']}"
        assert main(["simulate", str(TEST_B), "--case", r["case"], "--scheme", r["scheme"], "--seed", str(r["seed"]),
                     "--duration", "5", "--out", str(run)]) == 0
        m = json.loads((run / "metrics.json").read_text())
        for key in ("rms_e_w", "rms_qdot_m", "rms_e_v", "path_length_m", "T1", "T2", "alpha_m", "alpha_s", "seed",
                    "duration"):
            assert r[key] == m[key], (r["run"], key)
    summary = (out / "summary.md").read_text()
    assert "| s2 | B |" in summary and "(2)" in summary


def test_scheduler_and_two_worker_processes_give_the_same_table(small, tmp_path):
    path, _, local = small
    with dask_cluster(workers=2) as address:
        out = tmp_path / "remote"
        assert main(["study", str(path), "--out", str(out), "--cluster", address, "--workers", "2"]) == 0
        remote = table.read(out / table.RESULTS)
        assert _comparable(remote) == _comparable(local)
        assert len({r["worker"] for r in remote}) == 2


def test_killed_study_is_finished_by_resume_without_running_a_run_twice(small, tmp_path):
    path, _, reference = small
    out = tmp_path / "killed"
    proc = subprocess.Popen([_bin("teleop"), "study", str(path), "--out", str(out), "--workers", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    parts = out / "parts"
    deadline = time.monotonic() + 300
    try:
        while len(list(parts.glob("*.parquet"))) < 3:
            assert proc.poll() is None, f"the study ended before it could be killed: {proc.stderr.read()[-2000:]}"
            assert time.monotonic() < deadline
            time.sleep(0.005)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)   # the study and its cluster: its own process group
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    schema = table.schema({a.key: a.values for a in spec.load(path).axes}, spec.load(path).metrics)
    before = {r["run_id"]: r for r in table.Table(out, schema, spec.load(path).describe(), resume=True).read().to_pylist()}
    assert 3 <= len(before) < 12, len(before)
    outcome = engine.run_study(spec.load(path), out, resume=True, workers=1)
    assert (outcome.ran, outcome.skipped) == (12 - len(before), len(before))
    after = table.read(out / table.RESULTS)
    assert _comparable(after) == _comparable(reference)
    for r in after:   # the rows from before the kill are those runs, not new ones
        if r["run_id"] in before:
            assert (r["worker"], r["wall_s"]) == (before[r["run_id"]]["worker"], before[r["run_id"]]["wall_s"])
    assert main(["study", str(path), "--out", str(out), "--resume"]) == 0   # nothing left: runs nothing
    assert table.read(out / table.RESULTS) == after


def test_a_failing_run_is_a_row_with_its_error_and_the_study_goes_on(tmp_path):
    trace = tmp_path / "trace.csv"
    trace.write_text("t_s,d1_s,d2_s\n0,0.05,0.05\n10,0.05,0.05\n")
    path = tmp_path / "fails.toml"
    path.write_text(f'[study]\nscenario = "{TEST_B}"\nduration_s = 1\nmetrics = ["rms_e_w"]\n'
                    f'[axes]\n"delay.d1" = ["constant:0.05", "trace:{trace}"]\n')
    study = spec.load(path)
    runs = spec.resolve(study)   # valid when resolved ...
    trace.unlink()               # ... gone when its worker builds the link
    outcome = engine.run_study(study, tmp_path / "out", workers=1, runs=runs)
    ok, bad = outcome.rows
    assert ok["error"] is None and ok["rms_e_w"] > 0
    assert bad["rms_e_w"] is None and "trace.csv" in bad["error"], bad["error"]
    assert outcome.failed == 1
    assert "## Failed runs" in (tmp_path / "out" / "summary.md").read_text()


def test_unreachable_scheduler_is_one_line_and_exit_2(small, tmp_path):
    path = small[0]
    proc = subprocess.run([_bin("teleop"), "study", str(path), "--out", str(tmp_path / "o"),
                           "--cluster", f"tcp://127.0.0.1:{free_port()}"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    errors = [line for line in proc.stderr.splitlines() if line.startswith("teleop study")]
    assert len(errors) == 1 and "no Dask scheduler reachable" in errors[0], proc.stderr
    assert "Traceback" not in proc.stderr
    assert not (tmp_path / "o").exists()   # nothing written


def test_the_smallest_study_file_works_as_written(tmp_path):
    path = tmp_path / "smallest.toml"
    path.write_text(SMALLEST)
    out = tmp_path / "out"
    proc = subprocess.run([_bin("teleop"), "study", str(path), "--out", str(out), "--workers", "2"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = table.read(out / table.RESULTS)
    assert len(rows) == 16
    assert {k for k in ("case", "scheme", "link.loss_d2", "seed", "rms_e_w", "rms_qdot_m", "path_length_m", "wall_s")} <= set(rows[0])
    assert {r["link.loss_d2"] for r in rows} == {"none", "bernoulli:p=0.05"}
    assert all(r["error"] is None for r in rows)
    assert "runs/s" in proc.stderr and "ETA" in proc.stderr   # the progress bar
    assert (out / "study.png").stat().st_size > 10_000
