"""A recorded drive replayed: the same q_d tick by tick, deterministic, in-process as in lockstep."""

import numpy as np
import pytest

from teleop.apps.cli import main as teleop_main
from teleop.config import scenario, system
from teleop.operator import OperatorError, stream
from teleop.operator.hand import hand_torque
from teleop.operator.safety import Safety, Sample, command
from teleop.runners import inprocess as runner

SCENARIOS = scenario.Path(__file__).resolve().parents[3] / "scenarios"
PERIOD_S = 1e-3
PRESS_S, RELEASE_S, END_S = 0.2, 2.0, 5.0


def _drive(sc, path):
    """A person's drive through the safety rules and the mapping: released for PRESS_S, then full
    forward with a slight left turn and enable held until RELEASE_S, then released; a sample a tick."""
    safety, mapping, out = Safety(sc.operator.timeout_s), sc.operator_mapping(), stream.StreamWriter(path)
    for j in range(int(round(END_S / PERIOD_S))):
        t = j * PERIOD_S
        held = PRESS_S <= t < RELEASE_S
        safety.offer(Sample(t, (-0.2, -1.0) if held else (0.0, 0.0), (False,) * 5 + (held,), held))
        hands = safety.step(t, False)
        out.add(t, hands, command(hands, mapping), (np.nan, np.nan))   # τ_h: the run's own, not this drive's
    out.close()


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    sc = scenario.load(SCENARIOS / "test_b.toml")
    run_dir = tmp_path_factory.mktemp("drive")
    _drive(sc, run_dir / stream.FILE_NAME)
    return f"replay:{run_dir}"


def _spec(overrides, case, duration_s):
    return system.spec(scenario.load(SCENARIOS / "test_b.toml", overrides), case, "B", 1, duration_s)


def test_two_replays_are_equal_and_the_drive_moves_the_robot(replay, same_trajectory):
    rs = _spec([f'operator.source="{replay}"'], "s0", END_S)
    a, b = runner.simulate(rs).trajectory, runner.simulate(rs).trajectory
    same_trajectory(a, b)
    v = a["v_s"][:, 0]
    t = np.arange(len(v)) * PERIOD_S
    # Full forward asks for 1 m/s: the 31 kg robot, felt through the device, passes half of it in
    # 1.8 s; let go, the arm's spring returns the device and the robot slows, below 0.15 m/s 2.5 s on.
    assert v[t < RELEASE_S].max() > 0.5
    assert np.abs(v[t >= RELEASE_S + 2.5]).max() < 0.15
    # τ_h is the arm's, toward the replayed q_d, at each tick's start.
    hp, rows = rs.scenario.hand(), system.leader(rs).operator_rows
    k = int(1.0 / PERIOD_S)
    q, qd = a["q_m"][k], a["qdot_m"][k]
    assert tuple(a["tau_h"][k]) == hand_torque(hp, (rows[k, 2], rows[k, 3]), (q[0], q[1]), (qd[0], qd[1]))[0]


def test_two_lockstep_replays_are_equal_bit_for_bit_and_equal_teleop_simulate(replay, tmp_path, same_trajectory):
    """The commands a user runs: `teleop simulate` and two lockstep launches with the same replay."""
    common = [str(SCENARIOS / "test_b.toml"), "--case", "s2", "--duration", "3", "--operator", replay]
    assert teleop_main(["simulate", *common, "--out", str(tmp_path / "sim")]) == 0
    for k in (1, 2):
        assert teleop_main(["launch", *common, "--clock", "lockstep", "--rerun", "off",
                            "--out", str(tmp_path / f"lockstep{k}")]) == 0
    first, second, simulated = (dict(np.load(tmp_path / d / "trajectory.npz")) for d in ("lockstep1", "lockstep2", "sim"))
    assert np.abs(first["v_s"][:, 0]).max() > 0.1   # the replayed hands drove
    same_trajectory(second, first)
    same_trajectory(first, simulated)


def test_a_stream_that_is_not_one_is_refused(tmp_path):
    (tmp_path / stream.FILE_NAME).write_text("not parquet")
    with pytest.raises(OperatorError, match="not an operator stream"):
        stream.replay_rows(stream.find(tmp_path), PERIOD_S, PERIOD_S / 2)
    with pytest.raises(OperatorError, match="no operator stream there"):
        stream.find(tmp_path / "elsewhere")
