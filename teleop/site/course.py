"""The course on the operator's console (teleop/operator/live.py, given it by the leader site): what the page draws of [task]
(teleop/config/task.py), and, from the follower's pose as the leader sees it (its delivered
velocity integrated), the contact and the task's timer that the page shows.

The page sees what the leader sees: the contact here is the follower's contact model
(follower_site/contact.py) at the seen pose, and the marks and the goal are counted as the task
metrics count them (teleop/results/task.py), on the seen path. The follower's own contact is what
pushes back, through f_e and the loop; this is its picture, one delay late like the rest of the page.

The tick appends its seen pose; every FEED_TICKS ticks the steps go to the counter at once and the
contact is evaluated (a step's numpy calls cost more than the tick has: one call per 32 ticks is a
few microseconds a tick).
"""

import numpy as np

from follower_site.contact import contact_force
from teleop.config import system
from teleop.results.task import Course

FEED_TICKS = 32   # 32 ms at 1 kHz: the page's status goes out at 30 Hz


class CourseView:
    """The contact and the timer of the seen pose, for the page's status."""

    def __init__(self, sc):
        self.task = sc.task
        self.contact = system.contact(sc)
        self.course = Course(self.task) if self.task.has_course else None
        self.t: list[float] = []
        self.poses: list[tuple[float, float]] = []
        self.last = (0.0, 0.0)   # where the last fed step ended: the start
        self.force_N = self._contact()   # here, before the run's clock: its first call loads the geometry's kernel

    def step(self, t_s: float, pose) -> dict:
        """The seen pose (x, y, φ) at t_s: the status's "course" entries, {"contact_N": the
        contact's spring force k δ [N] at the seen pose (its overlap with the obstacles),
        "passed": marks passed, "marks": their number, "started_s", "goal_s": the timer's start
        and stop (None until then)}, as of the last feed."""
        self.t.append(t_s)
        self.poses.append((pose[0], pose[1]))
        if len(self.t) >= FEED_TICKS:
            self._feed()
        c = self.course
        return {"contact_N": float(self.force_N), "marks": len(self.task.marks),
                "passed": len(c.passed) if c else 0, "started_s": c.started if c else None,
                "goal_s": c.goal if c else None}

    def _feed(self) -> None:
        p1 = np.array(self.poses)
        p0 = np.concatenate([np.array([self.last]), p1[:-1]])
        if self.course is not None and self.course.goal is None:
            self.course.feed(np.array(self.t), p0, p1)
        self.force_N = self._contact()
        self.last = self.poses[-1]
        self.t.clear()
        self.poses.clear()

    def _contact(self) -> float:
        """k δ [N] at the newest seen position: the contact at rest there (the damping's part left out:
        it would put the light out while the pose still overlaps, moving away)."""
        x, y = self.poses[-1] if self.poses else self.last
        return contact_force.py_func(self.contact, x, y, 0.0, 0.0, 0.0, 0.0)[1]   # as written: a compiled call costs more
