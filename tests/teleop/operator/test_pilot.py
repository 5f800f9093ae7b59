"""The course source (teleop/operator/pilot.py) drives each shipped course by itself, in-process:
every gate in order, the goal reached, no collision, the task metrics where docs/operator.md
states them. The bands hold seeds 1 to 10 (Test B s2, its delays drawn from the seed) with a
margin: slalom 36.3-38.4 s, 17.8-18.2 m, RMS deviation 0.17-0.28 m; corridor 29.3-29.6 s,
14.48-14.55 m, 0.07-0.11 m."""

from pathlib import Path

import numpy as np
import pytest

from teleop.config import scenario, system
from teleop.runners import inprocess

COURSES = Path(__file__).resolve().parents[3] / "scenarios" / "courses"
SEEDS = (1, 2, 3)
# course: (completion time [s], path length [m], RMS deviation [m]) bands
BANDS = {"slalom": ((35.5, 39.5), (17.5, 18.5), (0.1, 0.35)),
         "corridor": ((28.8, 30.2), (14.3, 14.8), (0.03, 0.15))}


@pytest.fixture(scope="module")
def driven():
    """{course: [metrics["task"] of each seed]}."""
    out = {}
    for name in BANDS:
        sc = scenario.load(COURSES / f"{name}.toml")
        out[name] = [inprocess.simulate(system.spec(sc, seed=seed)).metrics["task"] for seed in SEEDS]
    return out


@pytest.mark.parametrize("name", sorted(BANDS))
def test_the_course_source_drives_the_course_gate_by_gate_to_the_goal(driven, name):
    sc = scenario.load(COURSES / f"{name}.toml")
    (t_lo, t_hi), (p_lo, p_hi), (d_lo, d_hi) = BANDS[name]
    for seed, m in zip(SEEDS, driven[name]):
        assert m["passed"] == list(range(len(sc.task.gates))) and m["in_order"] and m["missed"] == [], (seed, m)
        assert m["goal_s"] is not None and m["goal_s"] < sc.run.duration_s, (seed, m)
        assert m["collisions"]["count"] == 0, (seed, m)
        assert t_lo < m["completion_time_s"] < t_hi and p_lo < m["path_length_m"] < p_hi, (seed, m)
        assert d_lo < m["deviation_rms_m"] < d_hi and m["deviation_max_m"] < 4 * d_hi, (seed, m)
        # the timer starts at the first gate: the robot starts at rest, a gate's distance before it
        assert 0.0 < m["started_s"] < m["goal_s"] and np.isclose(m["completion_time_s"], m["goal_s"] - m["started_s"])
    # the seeds differ (their delays), so the bands are about a spread, not one run
    assert len({m["completion_time_s"] for m in driven[name]}) == len(SEEDS)
