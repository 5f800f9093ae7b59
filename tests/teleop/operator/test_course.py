"""The course on the console (teleop/operator/course.py, teleop/site/course.py, through the live operator's status): the
page gets the course's geometry, and, on the pose the leader sees, the contact while that pose
overlaps an obstacle and the timer from the first gate to the goal, as the task metrics count them."""

import json

import numpy as np
import pytest

from scripted import Scripted

from teleop.config import scenario
from teleop.operator import stream
from teleop.operator.course import geometry
from teleop.operator.live import LiveOperator
from teleop.site.course import FEED_TICKS, CourseView

SCENARIOS = scenario.Path(__file__).resolve().parents[3] / "scenarios"

# A gate at x = 1 m, a pole on the line at x = 2 m, the goal at x = 3 m (its edge at 2.5 m).
COURSE = ["task.gates=[[1.0, -1.0, 1.0, 1.0]]", "task.goal=[3.0, 0.0, 0.5]", "task.circles=[[2.0, 0.0, 0.05]]"]


def test_the_paper_shows_no_course():
    sc = scenario.load(SCENARIOS / "paper.toml")
    assert geometry(sc.task) is None


def test_the_seen_pose_times_the_course_and_lights_the_contact(tmp_path):
    sc = scenario.load(SCENARIOS / "paper.toml", COURSE)
    shape = geometry(sc.task)
    assert shape["gates"] == [[1.0, -1.0, 1.0, 1.0]] and shape["circles"] == [[2.0, 0.0, 0.05]]
    assert shape["line"] == [[0.0, 0.0], [1.0, 0.0], [3.0, 0.0]] and json.loads(json.dumps(shape)) == shape
    rows, src, now = np.array([[-np.inf, np.inf, 0.0, 0.0]]), Scripted(), [0.0]
    op = LiveOperator(src, sc, rows, tmp_path / stream.FILE_NAME, CourseView(sc))
    op.start(lambda: now[0])
    forward = np.array([1.0, 0.0])          # the delivered velocity: 1 m/s straight on
    for j in range(3000):
        now[0] = j * 1e-3
        op.tick(now[0], False, "ok", np.zeros(4), forward)
    op.close()
    seen = [s["course"] for s in src.shown]
    x = np.array([s["pose"][0] for s in src.shown])
    assert seen[-1]["marks"] == 1 and seen[-1]["passed"] == 1
    assert seen[-1]["started_s"] == pytest.approx(1.0, abs=2e-3) and seen[-1]["goal_s"] == pytest.approx(2.5, abs=2e-3)
    lag = FEED_TICKS * 1e-3 + 1e-3              # the status is at most a feed behind the pose
    started = np.array([s["started_s"] is not None for s in seen])
    assert not started[x < 1.0].any() and started[x > 1.0 + lag].all()
    # the robot's disc (0.31 m) touches the pole (0.05 m) from x = 1.64 m to 2.36 m
    touching = np.array([s["contact_N"] > 0.0 for s in seen])
    assert touching[(x > 1.64 + lag) & (x < 2.36)].all() and not touching[(x < 1.64) | (x > 2.36 + lag)].any()
    assert json.dumps(src.shown[-1])   # what the console sends as it is
