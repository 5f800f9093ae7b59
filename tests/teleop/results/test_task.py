"""metrics.json["task"] on trajectories drawn by hand: gates passed in order or missed, a gate
crossed backwards not counted, the timer, the goal, the collisions, the deviation and the path."""

import numpy as np
import pytest

from teleop.config.task import TaskConfig
from teleop.results import metrics
from teleop.results.task import task_metrics

PERIOD = 1e-3
GATES = ((2.0, -1.0, 2.0, 1.0), (4.0, -1.0, 4.0, 1.0), (6.0, -1.0, 6.0, 1.0))


def _task(**kw) -> TaskConfig:
    base = dict(gates=GATES, waypoints=(), goal=(8.0, 0.0, 0.5), circles=(), walls=(), robot_radius_m=0.31,
                contact_stiffness_N_m=5000.0, contact_damping_N_s_m=240.0, contact_friction=0.5)
    return TaskConfig(**{**base, **kw})


def _run(xy: np.ndarray, f_n: np.ndarray | None = None) -> dict:
    n = len(xy)
    pose = np.zeros((n, 3))
    pose[:, :2] = xy
    return {"t": np.arange(n) * PERIOD, "pose": pose, "f_n": np.zeros(n) if f_n is None else f_n}


def _line(*points, per_m=1000) -> np.ndarray:
    """A path through the points at 1 mm a tick."""
    parts = []
    for a, b in zip(points[:-1], points[1:]):
        k = int(np.hypot(b[0] - a[0], b[1] - a[1]) * per_m)
        parts.append(np.linspace(a, b, k, endpoint=False))
    return np.concatenate(parts + [np.array([points[-1]])])


def test_a_straight_run_passes_every_gate_in_order_and_times_them():
    m = task_metrics(_run(_line((0.0, 0.0), (9.0, 0.0))), _task(), PERIOD)["task"]
    assert m["passed"] == [0, 1, 2] and m["missed"] == [] and m["in_order"]
    assert m["started_s"] == pytest.approx(2.0, abs=2e-3) and m["goal_s"] == pytest.approx(7.5, abs=2e-3)
    assert m["completion_time_s"] == pytest.approx(5.5, abs=3e-3)
    assert m["path_length_m"] == pytest.approx(7.5, abs=2e-3)       # until the goal
    assert m["deviation_max_m"] == pytest.approx(0.0, abs=1e-12)
    assert m["collisions"] == {"count": 0, "impulse_N_s": 0.0, "peak_force_N": 0.0, "contact_s": 0.0}


def test_a_gate_gone_round_is_missed_and_one_crossed_backwards_does_not_count():
    # round gate 1 (above it), through gate 2 backwards then forwards, to the goal
    xy = _line((0.0, 0.0), (3.0, 0.0), (3.0, 1.5), (5.0, 1.5), (5.0, 0.0), (7.0, 0.0), (5.5, 0.0), (9.0, 0.0))
    m = task_metrics(_run(xy), _task(), PERIOD)["task"]
    assert m["passed"] == [0, 2] and m["missed"] == [1] and not m["in_order"]
    assert m["deviation_max_m"] == pytest.approx(1.5, abs=2e-3)
    # the same gate crossed backwards only: it is not passed
    back = task_metrics(_run(_line((3.0, 0.0), (1.0, 0.0))), _task(), PERIOD)["task"]
    assert back["passed"] == [] and back["goal_s"] is None and back["completion_time_s"] is None


def test_waypoints_are_reached_within_their_radius():
    task = _task(gates=(), waypoints=((2.0, 0.5, 0.6), (4.0, -2.0, 0.3)))
    m = task_metrics(_run(_line((0.0, 0.0), (9.0, 0.0))), task, PERIOD)["task"]
    assert m["marks"] == "waypoints" and m["passed"] == [0] and m["missed"] == [1]


def test_collisions_are_counted_from_the_normal_force():
    xy = _line((0.0, 0.0), (9.0, 0.0))
    f_n = np.zeros(len(xy))
    f_n[1000:1200] = 10.0          # 0.2 s at 10 N
    f_n[3000:3100] = np.linspace(0, 50, 100)
    f_n[8000:8100] = 99.0          # after the goal: not the course's
    c = task_metrics(_run(xy, f_n), _task(), PERIOD)["task"]["collisions"]
    assert c["count"] == 2 and c["peak_force_N"] == 50.0 and c["contact_s"] == pytest.approx(0.299)
    assert c["impulse_N_s"] == pytest.approx(2.0 + 0.1 * 25, rel=1e-9)


def test_no_task_no_key_and_the_chunks_give_the_same_numbers(monkeypatch):
    no = _task(gates=(), goal=())
    assert task_metrics(_run(_line((0.0, 0.0), (1.0, 0.0))), no, PERIOD) == {}
    xy = _line((0.0, 0.0), (3.0, 0.0), (3.0, 1.5), (5.0, 1.5), (5.0, 0.0), (9.0, 0.0))
    f_n = np.where(np.arange(len(xy)) % 997 < 50, 3.0, 0.0)
    whole = task_metrics(_run(xy, f_n), _task(), PERIOD)
    monkeypatch.setattr(metrics, "CHUNK_ROWS", 777)
    chunked = task_metrics(_run(xy, f_n), _task(), PERIOD)["task"]
    for key, value in whole["task"].items():
        if key == "collisions":
            assert chunked[key] == pytest.approx(value, rel=1e-12), key
        else:
            assert chunked[key] == (pytest.approx(value, rel=1e-12) if isinstance(value, float) else value), key
