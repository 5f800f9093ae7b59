"""What the operator's console draws of the scenario's [task] (teleop/config/task.py): gates,
waypoints, obstacles, the goal and the centre line, in world metres. The contact and the timer the
page shows come with each status (teleop/site/course.py)."""


def geometry(task) -> dict | None:
    """What the page draws of [task], in world metres (None: no task)."""
    if not task.active:
        return None
    return {"gates": [list(g) for g in task.gates], "waypoints": [list(w) for w in task.waypoints],
            "goal": list(task.goal), "circles": [list(c) for c in task.circles], "walls": [list(w) for w in task.walls],
            "line": task.centre_line().tolist() if task.has_course else [], "robot_radius_m": task.robot_radius_m}
