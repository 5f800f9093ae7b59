"""`teleop trial` with real launches: a scripted operator in lockstep, three conditions of 1 s. The
trial is stopped (SIGTERM) while its second condition runs, then called again: it resumes with
that condition and writes no duplicate row; the third condition's follower fails (a fault
injected on the children's path), and it is a row with that error. The runner's logic at every
point of an interruption, with a stand-in for the launch: tests/teleop/trials/test_runner.py."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import waits
from faults import follower_fault

from teleop.apps.cli import main
from teleop.trials import spec, summary, table

ROOT = Path(__file__).resolve().parents[3]
TRIAL = f"""[trial]
operator = "script"
clock = "lockstep"
duration_s = 1
participants = ["P01", "P02", "P03"]
[profiles]
near = "constant:0.05"
mid = "constant:0.1"
faulty = "constant:0.07"
[courses]
b = "{ROOT / "scenarios" / "test_b.toml"}"
[product]
profile = ["near", "mid", "faulty"]
scheme = ["B"]
course = ["b"]
"""
def test_a_stopped_trial_resumes_without_a_duplicate_row_and_a_failed_run_is_a_row(tmp_path):
    # The follower of the run whose link is constant:0.07 raises at t = 0.5 s.
    env = {**os.environ, "PYTHONPATH": follower_fault(tmp_path, 0.5, markers=("constant:0.07",))}
    path, out = tmp_path / "trial.toml", tmp_path / "out"
    path.write_text(TRIAL)
    order = [c.name for c in spec.load(path).order(0)]
    assert order == ["b-B-near", "b-B-mid", "b-B-faulty"]
    command = [sys.executable, "-m", "teleop.apps.cli", "trial", str(path), "--participant", "P01", "--out", str(out),
               "--rerun", "off", "--record", "summary"]
    proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        waits.until(lambda: len(table.read(out)) == 1, 120, "the first condition's row", procs=[proc])
        waits.until(lambda: list((out / "P01").glob(".b-B-mid.partial-*")), 60, "the second condition started",
                    procs=[proc])
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert [r["condition"] for r in table.read(out)] == order[:1]
    assert [p.name for p in (out / "P01").iterdir()] == ["b-B-near"]   # the stopped run left nothing

    again = subprocess.run(command, env=env, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr[-3000:]
    rows = table.read(out)
    assert [(r["condition"], r["position"]) for r in rows] == [(name, k) for k, name in enumerate(order)]
    near, mid, faulty = rows
    assert near["outcome"] == mid["outcome"] == "completed" and near["error"] is mid["error"] is None
    assert mid["d2_delay_ms_mean"] == 100.0 and mid["d2_sent"] == 1000 and mid["rms_e_w"] > 0
    assert (out / mid["run_dir"] / "metrics.json").is_file()
    assert faulty["outcome"] == f"failed: {faulty['error']}" and faulty["rms_e_w"] is None
    assert "follower exited with status 1" in faulty["error"] and "injected fault" in faulty["error"]
    assert faulty["run_dir"] == "P01/b-B-faulty.failed" and (out / faulty["run_dir"]).is_dir()
    assert "3 of 3 conditions done (2 now, 1 failed)" in again.stdout
    assert (out / summary.FIGURE).stat().st_size > 10_000 and "b-B-faulty | 0 | 1 |" in (out / summary.SUMMARY).read_text()


def test_the_command_needs_its_three_arguments_or_the_summary_alone(tmp_path, capsys):
    assert main(["trial", "--participant", "P01", "--out", str(tmp_path / "o")]) == 2
    assert "a trial needs TRIAL.toml, --participant ID and --out DIR" in capsys.readouterr().err
    assert main(["trial", str(ROOT / "scenarios" / "trials" / "example.toml"), "--summary", str(tmp_path)]) == 2
    assert "--summary DIR redraws" in capsys.readouterr().err
    assert main(["trial", str(ROOT / "scenarios" / "trials" / "example.toml"), "--participant", "P09",
                 "--out", str(tmp_path / "o")]) == 2
    assert "--participant P09: not in [trial] participants" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


# A course of one gate between two walls and the goal 3 m on (the corridor's contact and pilot):
# the course source passes the gate at about 6 s and reaches the goal 2 s later (scheme B).
MINI_COURSE = f"""extends = "{ROOT / "scenarios" / "courses" / "corridor.toml"}"
[task]
gates = [[1.5, -0.8, 1.5, 0.8]]
goal = [3.0, 0.0, 0.6]
walls = [[0.8, 0.8, 3.0, 0.8, 0.1], [0.8, -0.8, 3.0, -0.8, 0.1]]
"""
COURSE_TRIAL = """[trial]
operator = "course"
clock = "lockstep"
duration_s = 9
participants = ["P01"]
[profiles]
near = "constant:0.05"
[courses]
mini = "mini.toml"
[product]
profile = ["near"]
scheme = ["B"]
course = ["mini"]
"""


def test_a_course_condition_runs_with_the_course_source_and_its_row_holds_the_task(tmp_path, capsys):
    (tmp_path / "mini.toml").write_text(MINI_COURSE)
    (tmp_path / "trial.toml").write_text(COURSE_TRIAL)
    out = tmp_path / "out"
    assert main(["trial", str(tmp_path / "trial.toml"), "--participant", "P01", "--out", str(out),
                 "--rerun", "off", "--record", "summary"]) == 0, capsys.readouterr().err
    (row,) = table.read(out)
    assert row["outcome"] == "completed" and row["course"] == "mini"
    assert row["task_marks"] == "gates" and row["task_passed"] == "[0]" and row["task_in_order"] is True
    assert 4.0 < row["task_started_s"] < row["task_goal_s"] < 9.0
    assert row["task_completion_time_s"] == row["task_goal_s"] - row["task_started_s"]
    assert row["task_collisions_count"] == 0 and row["task_path_length_m"] > 2.0
    # the summary draws the task's columns by default
    assert "task_completion_time_s" in (out / summary.SUMMARY).read_text()
