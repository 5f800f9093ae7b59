"""metrics.json["task"]: how the run did on the scenario's course ([task], teleop/config/task.py),
from the recorded trajectory, in-process and networked alike (the same chunks as the other
metrics: teleop/results/metrics.py).

| key                         | meaning                                                              |
|-----------------------------|----------------------------------------------------------------------|
| marks                       | "gates" or "waypoints" (or null: no course)                          |
| passed, missed              | the marks' indices passed, in the order passed, and those skipped: a mark counts when the robot's centre crosses a gate in the course's direction (reaches a waypoint) before any later mark; a later one passed first leaves it missed |
| in_order                    | every mark passed, in order                                          |
| started_s                   | when the first mark was passed: the timer's start (0 without marks)  |
| goal_s                      | when the centre first entered the goal after the timer started (null: never) |
| completion_time_s           | goal_s − started_s (null without the goal)                           |
| path_length_m               | the centre's path until the goal (or the run's end)                  |
| deviation_rms_m, deviation_max_m | the centre's distance to the centre line until then (null: no course) |
| collisions                  | count (contacts begun: f_n rising above 0), impulse_N_s (∫ f_n dt), peak_force_N (max f_n), contact_s (time in contact), until then |

Each is sampled at the exchange ticks (the rows): a crossing is the step between two rows' poses.
"""

import numpy as np

from teleop.config.task import TaskConfig
from teleop.kernels.geometry import polyline_distances
from teleop.results.metrics import chunks, source


def _crossed(p0: np.ndarray, p1: np.ndarray, a: np.ndarray, b: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(n, k): whether each step p0[i] → p1[i] crosses gate j's segment a[j] b[j] (k, 2) in the
    direction of its normal (every gate at once: a handful of array operations per call)."""
    d = p1 - p0
    offset = np.einsum("kc,kc->k", a, normals)
    side0 = p0 @ normals.T - offset
    side1 = p1 @ normals.T - offset
    through = (d @ normals.T > 0) & (side0 < 0) & (side1 >= 0)
    # where the step meets the gate's line, its position along the gate from a (0) to b (1)
    f = np.divide(-side0, side1 - side0, out=np.zeros_like(side0), where=side1 != side0)
    hit = p0[:, None, :] + f[:, :, None] * d[:, None, :]
    ab = b - a
    along = np.einsum("nkc,kc->nk", hit - a, ab) / np.einsum("kc,kc->k", ab, ab)
    return through & (along >= 0) & (along <= 1)


class Course:
    """The marks passed and the goal, fed chunk by chunk (these metrics; the console's timer:
    teleop/site/course.py)."""

    def __init__(self, task: TaskConfig):
        self.task = task
        gates = np.array(task.gates, dtype=np.float64).reshape(-1, 4)
        self.a, self.b, self.normals = gates[:, :2], gates[:, 2:], task.gate_normals()
        self.waypoints = np.array(task.waypoints, dtype=np.float64).reshape(-1, 3)
        self.passed: list[int] = []
        self.next = 0
        self.started = None if task.marks else 0.0
        self.goal = None

    def feed(self, t: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> None:
        """Steps p0[i] → p1[i], reaching p1[i] at t[i]."""
        tk = self.task
        if tk.gates:
            hits = _crossed(p0, p1, self.a, self.b, self.normals)
        else:
            w = self.waypoints
            hits = np.hypot(p1[:, None, 0] - w[:, 0], p1[:, None, 1] - w[:, 1]) <= w[:, 2]
        at_goal = np.hypot(*(p1 - np.array(tk.goal[:2])).T) <= tk.goal[2] if tk.goal else np.zeros(len(t), bool)
        for i in np.flatnonzero(hits.any(axis=1) | at_goal):
            if self.goal is not None:
                return
            for k in range(self.next, hits.shape[1]):
                if hits[i, k]:
                    self.passed.append(k)
                    self.next = k + 1
                    if self.started is None:
                        self.started = float(t[i])
            if self.started is not None and at_goal[i]:
                self.goal = float(t[i])

    def result(self) -> dict:
        n = len(self.task.marks)
        goal = self.goal
        return {"marks": "gates" if self.task.gates else "waypoints" if self.task.waypoints else None,
                "passed": self.passed, "missed": [k for k in range(n) if k not in self.passed],
                "in_order": self.passed == list(range(n)), "started_s": self.started, "goal_s": goal,
                "completion_time_s": None if goal is None else goal - self.started}


def task_metrics(traj, task: TaskConfig, period_s: float) -> dict:
    """{"task": the table above} for a scenario with a task, {} without one (the paper's runs)."""
    if not task.active:
        return {}
    src = source(traj)
    course = Course(task) if task.has_course else None
    line = task.centre_line()
    path, dev_sq, dev_max, n_rows = 0.0, 0.0, 0.0, 0
    impulse, peak, in_contact, count = 0.0, 0.0, 0, 0
    prev_xy, prev_fn = None, 0.0
    for _, c in chunks(src, ("t", "pose", "f_n")):
        t, xy, f_n = c["t"], np.ascontiguousarray(c["pose"][:, :2]), c["f_n"]
        p0 = np.concatenate([xy[:1] if prev_xy is None else prev_xy, xy[:-1]])
        if course is not None and course.goal is None:
            course.feed(t, p0, xy)
        done = course is not None and course.goal is not None
        keep = t <= course.goal if done else np.ones(len(t), bool)   # the rows up to the goal
        dist = np.empty(int(np.sum(keep)) if course is not None else 0)
        if dist.size:
            polyline_distances(line, xy[keep], dist)
        path += float(np.sum(np.hypot(*(xy - p0)[keep].T)))
        dev_sq += float(np.sum(np.square(dist)))
        dev_max = max(dev_max, float(np.max(dist, initial=0.0)))
        n_rows += dist.size
        fk = f_n[keep]
        before = np.concatenate([[prev_fn], fk[:-1]])
        count += int(np.sum((fk > 0) & (before <= 0)))
        impulse += float(np.sum(fk)) * period_s
        peak = max(peak, float(np.max(fk, initial=0.0)))
        in_contact += int(np.sum(fk > 0))
        prev_xy, prev_fn = xy[-1:], float(f_n[-1])
        if done and not keep[-1]:
            break
    out = course.result() if course is not None else {"marks": None}
    out.update(path_length_m=path, deviation_rms_m=float(np.sqrt(dev_sq / n_rows)) if n_rows else None,
               deviation_max_m=dev_max if n_rows else None,
               collisions={"count": count, "impulse_N_s": impulse, "peak_force_N": peak,
                           "contact_s": in_contact * period_s})
    return {"task": out}


def task_line(task: dict) -> str:
    """The run's summary line of its task (`teleop simulate` and `teleop launch` print it)."""
    c = task["collisions"]
    hits = f"{c['count']} collision{'' if c['count'] == 1 else 's'}"
    if c["count"]:
        hits += f" ({c['impulse_N_s']:.2f} N s, peak {c['peak_force_N']:.0f} N)"
    if task["marks"] is None:
        return f"task: {hits}, path {task['path_length_m']:.2f} m"
    n = len(task["passed"]) + len(task["missed"])
    goal = ("goal not reached" if task["goal_s"] is None
            else f"goal in {task['completion_time_s']:.2f} s from the first {task['marks'][:-1]}")
    return (f"course: {len(task['passed'])} of {n} {task['marks']} passed{' in order' if task['in_order'] else ''}, "
            f"{goal}, {hits}, path {task['path_length_m']:.2f} m, deviation RMS {task['deviation_rms_m']:.3f} m "
            f"(max {task['deviation_max_m']:.2f} m)")
