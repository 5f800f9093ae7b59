"""One participant's conditions, with a stand-in for the launch (a run directory written whole or
not at all, as a launch writes it, in no time): a row per condition in the participant's order,
with the run's figures and its task table flattened; an interrupted trial resumes and writes no
duplicate row, wherever it was interrupted; a failed run is a row with its error and the trial
goes on; a person's trial waits on its ready screen. The same with real launches:
tests/teleop/apps/test_trial.py."""

import json
from pathlib import Path

import pytest

from teleop.errors import RunFailure
from teleop.results.outputs import staged, write_json
from teleop.trials import runner, spec, summary, table

ROOT = Path(__file__).resolve().parents[3]
TRIAL = f"""[trial]
operator = "{{operator}}"
clock = "{{clock}}"
duration_s = 1
participants = 4
[profiles]
near = "constant:0.05"
far = "constant:0.2"
[courses]
b = "{ROOT / "scenarios" / "test_b.toml"}"
[product]
profile = ["near", "far"]
scheme = ["A", "B"]
course = ["b"]
"""


def _trial(tmp_path: Path, operator: str = "script", clock: str = "lockstep") -> spec.Trial:
    path = tmp_path / "trial.toml"
    path.write_text(TRIAL.format(operator=operator, clock=clock))
    return spec.load(path)


class Launches:
    """Stands in for `teleop launch`: fail names conditions whose run fails (RunFailure, its outputs
    kept in DIR.failed), interrupt one interrupted before its run is written (Ctrl-C mid-run),
    killed one interrupted after (between the run and its row)."""

    def __init__(self, fail=(), interrupt=None, killed=None):
        self.fail, self.interrupt, self.killed, self.ran = fail, interrupt, killed, []

    def __call__(self, condition: spec.Condition, run_dir: Path) -> dict:
        self.ran.append(condition.name)
        if condition.name == self.interrupt:
            raise KeyboardInterrupt
        metrics = {"rms_e_w": 0.01 * len(self.ran), "wall_s": 0.5, "path_length_m": 1.0,
                   "link": {"d2": {"realised": {"achieved_delay_ms": {"mean": 50.0}, "counts": {"lost": 3}}}},
                   "supervision": {"follower": {"safe_stops": 1}},
                   "task": {"time_s": 10.0 + len(self.ran), "collisions": 2, "gates": {"passed": 3}, "done": True}}
        with staged(run_dir, keep_on=(RunFailure,)) as stage:
            if condition.name in self.fail:
                raise RunFailure(f"follower exited with status 1: injected fault in {condition.name}")
            write_json(stage / "metrics.json", metrics)
        if condition.name == self.killed:
            raise KeyboardInterrupt
        return metrics


def _run(trial, out, launches, participant="P1", index=1) -> int:
    runner.open_dir(out, trial)
    return runner.run_participant(trial, participant, index, out, launches)


def test_a_trial_writes_a_row_per_condition_in_the_order_with_the_task_flattened(tmp_path):
    trial, out, launches = _trial(tmp_path), tmp_path / "out", Launches()
    assert _run(trial, out, launches) == 4
    rows = table.read(out)
    order = [c.name for c in trial.order(1)]
    assert launches.ran == order == [r["condition"] for r in rows]
    assert [r["position"] for r in rows] == [0, 1, 2, 3] and {r["index"] for r in rows} == {1}
    first = rows[0]
    assert (first["profile"], first["scheme"], first["course"], first["case"]) == ("near", "B", "b", "s2")
    assert (first["outcome"], first["error"], first["run_dir"]) == ("completed", None, f"P1/{order[0]}")
    assert (first["d2_delay_ms_mean"], first["d2_lost"], first["follower_safe_stops"]) == (50.0, 3, 1)
    assert first["d1_delay_ms_mean"] is None and first["leader_lateness_ms_p99"] is None   # not in its metrics
    assert (first["task_time_s"], first["task_collisions"], first["task_gates_passed"], first["task_done"]) == \
        (11.0, 2.0, 3.0, True)
    summary.write(out, trial.describe(), rows)
    assert (out / summary.FIGURE).stat().st_size > 10_000
    text = (out / summary.SUMMARY).read_text()   # the task's columns by default
    assert "| condition | completed | failed | task_collisions | task_gates_passed | task_time_s |" in text


@pytest.mark.parametrize("where", ["interrupt", "killed"])
def test_an_interrupted_trial_resumes_where_it_stopped_without_a_duplicate_row(tmp_path, where):
    trial, out = _trial(tmp_path), tmp_path / "out"
    order = [c.name for c in trial.order(2)]
    with pytest.raises(KeyboardInterrupt):
        _run(trial, out, Launches(**{where: order[1]}), index=2)
    assert [r["condition"] for r in table.read(out)] == order[:1]
    again = Launches()
    assert _run(trial, out, again, index=2) == (3 if where == "interrupt" else 2)
    rows = table.read(out)
    # killed after its run was written: the row comes from the run directory, the run is not run again
    assert again.ran == order[1 if where == "interrupt" else 2:]
    assert [r["condition"] for r in rows] == order and [r["position"] for r in rows] == [0, 1, 2, 3]
    assert all(r["outcome"] == "completed" for r in rows)
    assert _run(trial, out, Launches(), index=2) == 0 and len(table.read(out)) == 4   # done: nothing again


def test_a_failed_condition_is_a_row_with_its_error_and_the_trial_goes_on(tmp_path):
    trial, out = _trial(tmp_path), tmp_path / "out"
    order = [c.name for c in trial.order(0)]
    assert _run(trial, out, Launches(fail=(order[1],)), index=0) == 4
    rows = {r["condition"]: r for r in table.read(out)}
    failed = rows[order[1]]
    assert failed["error"] == f"follower exited with status 1: injected fault in {order[1]}"
    assert failed["outcome"] == "failed: " + failed["error"] and failed["run_dir"] == f"P1/{order[1]}.failed"
    assert failed["rms_e_w"] is None and (out / failed["run_dir"]).is_dir()
    assert all(rows[c]["error"] is None for c in order if c != order[1])
    summary.write(out, trial.describe(), list(rows.values()))
    assert f"- P1, {order[1]} (position 1): follower exited" in (out / summary.SUMMARY).read_text()


def test_participants_share_the_directory_and_keep_their_indices(tmp_path):
    trial, out = _trial(tmp_path), tmp_path / "out"
    _run(trial, out, Launches(), participant="P1", index=1)
    _run(trial, out, Launches(), participant="P2", index=2)
    rows = table.read(out)
    assert len(rows) == 8 and len({(r["participant"], r["condition"]) for r in rows}) == 8
    with pytest.raises(runner.UserError, match="--index 1: participant P1 has it"):
        runner.check_index(rows, "P3", 1, out)
    with pytest.raises(runner.UserError, match="P2: has index 2"):
        runner.check_index(rows, "P2", 3, out)
    with pytest.raises(ValueError):
        table.append(out, rows[0])   # a (participant, condition) is one row


def test_a_directory_of_another_trial_is_refused(tmp_path):
    out = tmp_path / "out"
    runner.open_dir(out, _trial(tmp_path))
    runner.open_dir(out, _trial(tmp_path))   # the same trial: resumed
    edited = tmp_path / "edited.toml"
    edited.write_text(TRIAL.format(operator="script", clock="lockstep").replace("constant:0.2", "constant:0.3"))
    with pytest.raises(runner.OutputError, match="holds another trial .its conditions in .*trial.json differ"):
        runner.open_dir(out, spec.load(edited))
    edited.write_text(TRIAL.format(operator="script", clock="lockstep").replace("[profiles]", 'metrics = ["d1_lost"]\n'
                                                                               "[profiles]"))
    runner.open_dir(out, spec.load(edited))   # another figure of the same trial
    assert runner.described(out)["metrics"] == ["d1_lost"]
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("")
    with pytest.raises(runner.OutputError, match="holds no trial"):
        runner.open_dir(tmp_path / "full", _trial(tmp_path))


class Screen:
    """Stands in for the ready screen (teleop.trials.ready.Screen): answers, one per ready(), and
    what the runner told it."""

    def __init__(self, answers):
        self.answers, self.told = list(answers), []

    def ready(self, condition, position, total, run_dir):
        self.told.append(("ready", condition.name, position, total, run_dir.name))
        return self.answers.pop(0)

    def ended(self, condition, position, error):
        self.told.append(("ended", condition.name, position, error))

    def finished(self, stopped):
        self.told.append(("finished", stopped))


def test_a_persons_trial_waits_on_its_ready_screen(tmp_path, capsys):
    trial, out = _trial(tmp_path, operator="console", clock="realtime"), tmp_path / "out"
    assert trial.live
    order = [c.name for c in trial.order(3)]
    screen, launches = Screen([True, False]), Launches(fail=(order[0],))   # start the first, stop before the second
    runner.open_dir(out, trial)
    assert runner.run_participant(trial, "P1", 3, out, launches, screen) == 1
    assert launches.ran == order[:1] and [r["condition"] for r in table.read(out)] == order[:1]
    error = f"follower exited with status 1: injected fault in {order[0]}"
    assert screen.told == [("ready", order[0], 0, 4, order[0]), ("ended", order[0], 0, error),
                           ("ready", order[1], 1, 4, order[1]), ("finished", True)]
    assert f"stopped before {order[1]}" in capsys.readouterr().err
    screen = Screen([True, True, True])
    assert runner.run_participant(trial, "P1", 3, out, Launches(), screen) == 3
    assert [t[0] for t in screen.told] == ["ready", "ended"] * 3 + ["finished"] and screen.told[-1] == ("finished", False)


def test_the_summary_redraws_from_the_directory_alone(tmp_path, capsys):
    from teleop.apps.cli import main

    trial, out = _trial(tmp_path), tmp_path / "out"
    _run(trial, out, Launches())
    assert main(["trial", "--summary", str(out)]) == 0
    assert capsys.readouterr().out.split() == [str(out / summary.FIGURE), str(out / summary.SUMMARY)]
    assert json.loads((out / runner.DESCRIPTION).read_text())["conditions"][0]["name"] == "b-A-near"
    assert main(["trial", "--summary", str(tmp_path)]) == 2
    assert "not a trial directory" in capsys.readouterr().err
