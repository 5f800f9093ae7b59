"""[task]: the shipped courses load, the paper's scenarios have none, and a bad [task] is refused
in one line naming the file and the key."""

from pathlib import Path

import numpy as np
import pytest

from teleop.apps.cli import main
from teleop.config import scenario
from teleop.config.scenario import ScenarioError

ROOT = Path(__file__).resolve().parents[3]
COURSES = ROOT / "scenarios" / "courses"


def test_the_paper_has_no_task(test_b, test_c):
    assert not test_b.task.active and not test_c.task.active
    assert test_b.task.obstacles().shape == (0, 5)


@pytest.mark.parametrize("name, marks", [("slalom", 4), ("corridor", 4)])
def test_the_shipped_courses_load_with_their_gates_goal_and_obstacles(name, marks):
    sc = scenario.load(COURSES / f"{name}.toml")
    t = sc.task
    assert len(t.gates) == marks and t.has_course and sc.operator.source == "course"
    line = t.centre_line()
    assert line.shape == (marks + 2, 2) and tuple(line[0]) == (0.0, 0.0) and tuple(line[-1]) == t.goal[:2]
    # each gate's normal points the way the course goes through it
    n = t.gate_normals()
    assert np.all(np.einsum("ij,ij->i", n, line[1:-1] - line[:-2]) > 0)
    assert t.obstacles().shape[0] == len(t.circles) + len(t.walls) > 0


def _write(tmp_path: Path, task: str) -> Path:
    path = tmp_path / "bad.toml"
    path.write_text(f'extends = "{ROOT / "scenarios" / "test_b.toml"}"\n[task]\n{task}\n')
    return path


BAD = [
    ("gates = [[1.0, 2.0]]", "[task] gates[0]: expected 4 values, got 2"),
    ("gates = [[3.0, -1.0, 3.0, 1.0]]", "[task] goal: a course (gates or waypoints) needs a goal"),
    ("gates = [[3.0, 1.0, 3.0, 1.0]]\ngoal = [6.0, 0.0, 1.0]", "[task] gates[0]: its two posts are one point"),
    ("gates = [[2.0, 0.0, 4.0, 0.0]]\ngoal = [6.0, 0.0, 1.0]", "[task] gates[0]: its posts lie along the course's direction"),
    ("gates = [[3.0, -1.0, 3.0, 1.0]]\nwaypoints = [[1.0, 1.0, 0.5]]\ngoal = [6.0, 0.0, 1.0]",
     "[task] gates: a course is gates or waypoints, not both"),
    ("waypoints = [[2.0, 1.0, 0.0]]\ngoal = [6.0, 0.0, 1.0]", "[task] waypoints[0]: the radius must be positive"),
    ("goal = [6.0, 0.0]", "[task] goal: expected [x, y, radius]"),
    ("goal = [6.0, 0.0, -1.0]", "[task] goal: the radius must be positive"),
    ("circles = [[0.2, 0.0, 0.3]]", "[task] circles[0]: the robot"),
    ("walls = [[1.0, -1.0, 1.0, 1.0, 0.0]]", "[task] walls[0]: the thickness must be positive"),
    ("walls = [[1.0, -1.0, 1.0, 1.0, \"thick\"]]", "[task] walls[0][4]: expected a number"),
    ("contact_stiffness_N_m = 0.0", "[task] contact_stiffness_N_m: must be positive"),
    ("contact_damping_N_s_m = -1.0", "[task] contact_damping_N_s_m: must be ≥ 0"),
    ("robot_radius = 0.3", "unknown key [task] robot_radius"),
]


@pytest.mark.parametrize("task, words", BAD)
def test_a_bad_task_is_refused_naming_the_file_and_the_key(tmp_path, task, words):
    path = _write(tmp_path, task)
    with pytest.raises(ScenarioError) as err:
        scenario.load(path)
    message = str(err.value)
    assert message.startswith(f"{path}: ") and words in message and "\n" not in message, message


def test_the_command_line_says_it_in_one_line(tmp_path, capsys):
    path = _write(tmp_path, "goal = [6.0, 0.0]")
    assert main(["simulate", str(path), "--duration", "1", "--out", str(tmp_path / "r")]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "compiling the kernels" not in ln]
    assert len(err) == 1 and f"{path}: [task] goal: expected [x, y, radius]" in err[0], err
    assert not (tmp_path / "r").exists()


def test_an_override_is_checked_as_the_file_is():
    with pytest.raises(ScenarioError, match=r"slalom.toml: \[task\] goal: the radius must be positive"):
        scenario.load(COURSES / "slalom.toml", ["task.goal=[15.0, 0.0, 0.0]"])
