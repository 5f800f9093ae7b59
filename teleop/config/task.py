"""[task]: a course for the robot and its obstacles, and the contact with them (docs/operator.md).

A course is ordered gates or ordered waypoints, then a goal; the robot starts at the origin
heading along x (the paper's initial pose). Obstacles (circles, walls) push back on the robot
through the environment force f_e (follower_site/contact.py). A scenario without gates,
waypoints, goal and obstacles has no task: the paper's runs, unchanged.

| key                     | unit   | meaning                                                        |
|-------------------------|--------|----------------------------------------------------------------|
| gates                   | m      | [[x_a, y_a, x_b, y_b], ...]: a segment between two posts, passed when the robot's centre crosses it in the course's direction |
| waypoints               | m      | [[x, y, radius], ...]: reached when the centre comes within radius |
| goal                    | m      | [x, y, radius], a disc; [] for none                            |
| circles                 | m      | obstacles [[x, y, radius], ...]                                |
| walls                   | m      | obstacles [[x_1, y_1, x_2, y_2, thickness], ...]: a segment with a thickness, its ends rounded |
| robot_radius_m          | m      | the robot's disc, for the contact                              |
| contact_stiffness_N_m   | N/m    | k of the penalty contact                                       |
| contact_damping_N_s_m   | N s/m  | c_n, normal damping (and the wall friction's viscous slope)    |
| contact_friction        | -      | μ, the wall friction's Coulomb cap                             |

The course's direction at a mark is the centre line's there: from the previous mark (the start
for the first) to this one. The centre line: the start, each gate's midpoint or waypoint, the
goal's centre.
"""

from dataclasses import dataclass

import numpy as np

from teleop.errors import UserError
from teleop.kernels.geometry import nearest_on_segment

START = (0.0, 0.0)   # the robot's initial position [m]: the paper's pose starts at zero


@dataclass(frozen=True)
class TaskConfig:
    gates: tuple[tuple[float, float, float, float], ...]
    waypoints: tuple[tuple[float, float, float], ...]
    goal: tuple[float, ...]
    circles: tuple[tuple[float, float, float], ...]
    walls: tuple[tuple[float, float, float, float, float], ...]
    robot_radius_m: float
    contact_stiffness_N_m: float
    contact_damping_N_s_m: float
    contact_friction: float

    @property
    def marks(self) -> tuple:
        """The course's marks in order: its gates, or its waypoints."""
        return self.gates or self.waypoints

    @property
    def has_course(self) -> bool:
        return bool(self.goal)

    @property
    def active(self) -> bool:
        """Whether the scenario has a task at all (a course, or obstacles)."""
        return bool(self.goal or self.marks or self.circles or self.walls)

    def centre_line(self) -> np.ndarray:
        """(n, 2) [m]: the start, each mark's centre (a gate's midpoint, a waypoint), the goal's centre."""
        pts = [START]
        pts += [((g[0] + g[2]) / 2, (g[1] + g[3]) / 2) for g in self.gates]
        pts += [(w[0], w[1]) for w in self.waypoints]
        pts += [(self.goal[0], self.goal[1])] if self.goal else []
        return np.array(pts, dtype=np.float64).reshape(-1, 2)

    def gate_normals(self) -> np.ndarray:
        """(n_gates, 2): each gate's unit normal in the course's direction there."""
        line = self.centre_line()
        out = np.zeros((len(self.gates), 2))
        for i, (xa, ya, xb, yb) in enumerate(self.gates):
            n = np.array([yb - ya, xa - xb]) / np.hypot(xb - xa, yb - ya)
            out[i] = n if n @ (line[i + 1] - line[i]) > 0 else -n
        return out

    def obstacles(self) -> np.ndarray:
        """(n, 5) capsules [x_a, y_a, x_b, y_b, ρ] [m] (follower_site/contact.py): a circle is a
        segment of zero length, a wall one of radius half its thickness."""
        rows = [(x, y, x, y, r) for x, y, r in self.circles]
        rows += [(x1, y1, x2, y2, th / 2) for x1, y1, x2, y2, th in self.walls]
        return np.array(rows, dtype=np.float64).reshape(-1, 5)


def check(t: TaskConfig, source: str, error: type[UserError], operator: str) -> None:
    """`error` (the scenario's) in one line naming the file and the key of the first thing wrong.
    operator: [operator] source (the course source needs a course)."""
    def bad(key: str, why: str):
        raise error(f"{source}: [task] {key}: {why}")

    if operator == "course" and not t.has_course:
        bad("goal", "[operator] source = 'course' drives a course: it needs a goal [x, y, radius] (and gates or waypoints)")

    for key in ("robot_radius_m", "contact_stiffness_N_m"):
        if not getattr(t, key) > 0:
            bad(key, f"must be positive, got {getattr(t, key)}")
    for key in ("contact_damping_N_s_m", "contact_friction"):
        if getattr(t, key) < 0:
            bad(key, f"must be ≥ 0, got {getattr(t, key)}")
    if t.gates and t.waypoints:
        bad("gates", "a course is gates or waypoints, not both")
    if t.goal and len(t.goal) != 3:
        bad("goal", f"expected [x, y, radius] in m, or [] for none; got {list(t.goal)}")
    if t.goal and not t.goal[2] > 0:
        bad("goal", f"the radius must be positive, got {t.goal[2]}")
    if t.marks and not t.goal:
        bad("goal", "a course (gates or waypoints) needs a goal, [x, y, radius]")
    for i, (xa, ya, xb, yb) in enumerate(t.gates):
        if (xa, ya) == (xb, yb):
            bad(f"gates[{i}]", "its two posts are one point")
    for i, w in enumerate(t.waypoints):
        if not w[2] > 0:
            bad(f"waypoints[{i}]", f"the radius must be positive, got {w[2]}")
    line = t.centre_line()
    if np.any(np.all(np.diff(line, axis=0) == 0.0, axis=1)):
        k = int(np.flatnonzero(np.all(np.diff(line, axis=0) == 0.0, axis=1))[0])
        bad(f"{'gates' if t.gates else 'waypoints'}[{k}]" if k < len(t.marks) else "goal",
            "its centre is the previous mark's (or the start): the course has no direction there")
    for i, (xa, ya, xb, yb) in enumerate(t.gates):
        d = line[i + 1] - line[i]
        along = np.array([xb - xa, yb - ya])
        if abs(along @ d) >= np.hypot(*along) * np.hypot(*d) * (1 - 1e-9):
            bad(f"gates[{i}]", "its posts lie along the course's direction: it cannot be crossed")
    for key, rows in (("circles", t.circles), ("walls", t.walls)):
        for i, row in enumerate(rows):
            if not row[-1] > 0:
                bad(f"{key}[{i}]", f"the {'radius' if key == 'circles' else 'thickness'} must be positive, got {row[-1]}")
    for i, (xa, ya, xb, yb, rho) in enumerate(t.obstacles()):
        cx, cy, _ = nearest_on_segment.py_func(xa, ya, xb, yb, *START)   # as written: the contact's nearest point
        if np.hypot(cx - START[0], cy - START[1]) < rho + t.robot_radius_m:
            key = f"circles[{i}]" if i < len(t.circles) else f"walls[{i - len(t.circles)}]"
            bad(key, f"the robot (a disc of robot_radius_m = {t.robot_radius_m} m at the start, the origin) "
                     "starts inside it")
