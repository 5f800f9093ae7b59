"""The robot driven into a wall (Test B s2, the course pilot heading for a goal behind it): the
contact takes energy out and puts none in, a lockstep launch computes it bit for bit as the
in-process runner does, the operator's device feels it within one round trip of the link (in the
launch's recording), and the recording draws the course and logs each contact."""

from pathlib import Path

import numpy as np
import pytest

import rrd_read

from teleop import recording
from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.recording import entities
from teleop.results import trajectory
from teleop.runners import inprocess

ROOT = Path(__file__).resolve().parents[3]
WALL_X, THICKNESS = 2.0, 0.1
DURATION_S = 9.0       # the contact begins at about 6.5 s; the leader hears of it 0.8 s later
# The scripted inputs off, so that f_e is the contact's alone; at rest on the start line.
SCENARIO = f"""extends = "{ROOT / "scenarios" / "test_b.toml"}"
[operator]
source = "course"
windows = []
[environment]
windows = []
[initial]
q_m = [0.0, 0.0]
z_s = [0.0, 0.0]
v_s = [0.0, 0.0]
[task]
goal = [4.0, 0.0, 0.5]
walls = [[{WALL_X}, -2.0, {WALL_X}, 2.0, {THICKNESS}]]
"""


@pytest.fixture(scope="module")
def wall(tmp_path_factory):
    """(scenario path, run spec, the in-process result)."""
    path = tmp_path_factory.mktemp("wall") / "wall.toml"
    path.write_text(SCENARIO)
    rs = system.spec(scenario.load(path), "s2", "B", 1, DURATION_S)
    return path, rs, inprocess.simulate(rs)


def _energy(traj: dict, sc) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(the follower's kinetic energy, the work the environment force has done on it, the wall's
    spring energy ½ k δ²) at each tick [J], from the recorded signals."""
    fp, t = sc.follower, sc.task
    v, w, vy = traj["v_s"][:, 0], traj["v_s"][:, 1], traj["v_y"]
    kinetic = 0.5 * fp.m * (v * v + vy * vy) + 0.5 * fp.J * w * w
    power = traj["f_e"][:, 0] * v + traj["f_e"][:, 1] * w + traj["f_ey"] * vy     # (4), (6)
    work = np.concatenate([[0.0], np.cumsum(power[:-1]) * 1e-3])   # the rows are 1 ms apart
    depth = np.maximum(0.0, traj["pose"][:, 0] + t.robot_radius_m - (WALL_X - THICKNESS / 2))
    return kinetic, work, 0.5 * t.contact_stiffness_N_m * depth ** 2


def test_the_wall_takes_energy_out_and_puts_none_in(wall):
    _, rs, result = wall
    traj = result.trajectory
    touching = traj["f_n"] > 0.0
    first = int(np.argmax(touching))
    last = first + int(np.argmax(~touching[first:]))      # the first contact's end: the robot bounced off
    kinetic, work, spring = _energy(traj, rs.scenario)
    assert 0.3 < traj["v_s"][first, 0] and traj["v_s"][last, 0] < 0.0           # in at speed, back out
    assert kinetic[last] < 0.1 * kinetic[first]                                  # 3.65 J in, 0.10 J out
    # passive: what the wall has given the robot never exceeds what is stored in its spring. The
    # rows resolve the contact to a tick: at the row after it begins the spring holds what the robot
    # sank since, at most ½ k (|v| h)², which the sampled work has not yet seen.
    h = rs.period_ns * 1e-9
    sunk = 0.5 * rs.scenario.task.contact_stiffness_N_m * (h * np.max(np.abs(traj["v_s"][:, 0]))) ** 2
    assert np.max(work + spring) <= sunk and work[last] < -0.9 * (kinetic[first] - kinetic[last])
    c = result.metrics["task"]["collisions"]
    assert c["count"] == 2 and c["peak_force_N"] == pytest.approx(np.max(traj["f_n"]))


@pytest.fixture(scope="module")
def launched(tmp_path_factory, wall):
    """The same run as a lockstep launch with its recording saved: (its directory, metrics.json)."""
    path, rs, _ = wall
    out = tmp_path_factory.mktemp("wall-launch") / "run"
    return out, launch(rs, path, [], "lockstep", out, direct=False, force=False, progress=False)


def test_lockstep_equals_in_process_bit_for_bit(launched, wall, same_trajectory):
    out, metrics = launched
    result = wall[2]
    same_trajectory(dict(np.load(out / "trajectory.npz")), result.trajectory)
    assert metrics["task"] == result.metrics["task"]


def _recorded(out, rs, site: str, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(sim_time [s], values) of one column of a site's series in the run's recording."""
    entity, cols = entities.series_of(site, trajectory.columns(rs.laws, site))[name]
    t_ns, values = rrd_read.read_scalars(out / recording.FILE_NAME)[1][entity]
    return t_ns * 1e-9, values[:, cols]


def test_a_collision_reaches_the_operator_within_one_round_trip(launched, wall):
    """τ_m, the torque the device renders against the hand, starts pulling back once the follower's
    state after the impact arrives (its delay d1), within the round trip d1 + d2: measured in the
    launch's recording (/follower/series F_n, /leader/series τ_m)."""
    out, _ = launched
    rs = wall[1]
    t_f, f_n = _recorded(out, rs, "follower", "f_n")
    t, tau = _recorded(out, rs, "leader", "tau_m")
    _, d1 = _recorded(out, rs, "leader", "d1")
    _, d2 = _recorded(out, rs, "follower", "d2")
    k = int(np.argmax(f_n[:, 0] > 0.0))
    hit = t_f[k]
    rate = np.diff(tau[::10, 0]) / 0.01                 # N m/s over 10 ms
    at = t[10::10]
    felt = at[np.flatnonzero((rate < -1.0) & (at > hit))[0]]
    assert hit + d1[k, 0] <= felt + 0.01 <= hit + d1[k, 0] + d2[k, 0], (hit, felt, d1[k], d2[k])
    assert np.all(rate[(at > hit - 2.0) & (at < hit + d1[k, 0])] > -1.0)   # not before the news


def test_the_recording_draws_the_course_and_logs_each_contact(launched, wall):
    out, _ = launched
    rrd = out / recording.FILE_NAME
    paths = rrd_read.entity_paths(rrd)
    line, _, goal, _, walls = entities.COURSE_PATHS
    assert {line, goal, walls, entities.CONTACTS_PATH} <= paths
    events = [text for _, text, _ in rrd_read.texts(rrd)["/follower/events"]]
    begins = [e for e in events if e == "contact begins"]
    ends = [e for e in events if e.startswith("contact ends (peak F_n ")]
    assert len(begins) == wall[2].metrics["task"]["collisions"]["count"] and len(ends) >= len(begins) - 1
