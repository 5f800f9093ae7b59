"""Closed-loop behaviour of the in-process runner: convergence, schemes, determinism, exchange."""

from pathlib import Path

import numpy as np
import pytest

from teleop.config import scenario, system
from teleop.results.metrics import FIGURE8_KEYS
from teleop.runners import inprocess as runner

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


def _run(sc, **kw):
    return runner.simulate(system.spec(sc, **kw))


def test_coordination_errors_converge_without_external_forces():
    sc = scenario.load(SCENARIOS / "test_b.toml", ["operator.windows=[]", "environment.windows=[]"])
    traj = _run(sc, case="s0", scheme="B", duration_s=60.0).trajectory
    e = traj["q_m"] - traj["z_s"]
    assert np.abs(e[-1000:]).max() < 1e-3
    assert np.abs(e[:1000]).max() > np.abs(e[-1000:]).max()  # it converged, it did not start there
    assert np.abs(traj["r_m"][-1000:]).max() < 1e-3 and np.abs(traj["r_s"][-1000:]).max() < 1e-3


def test_settings_a_and_b_coincide_without_delay(test_b):
    a = _run(test_b, case="s0", scheme="A").trajectory
    b = _run(test_b, case="s0", scheme="B").trajectory
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


@pytest.mark.parametrize("case", ["s4", "s5", "s6"])
def test_setting_b_lowers_velocities_and_velocity_error_at_large_delays(test_c, case):
    a = _run(test_c, case=case, scheme="A").metrics
    b = _run(test_c, case=case, scheme="B").metrics
    for key in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"):
        assert b[key] < a[key], key


@pytest.mark.parametrize("scn, case, scheme", [("test_b", "s2", "B"), ("test_c", "s6", "A"), ("test_c", "s6", "pd")])
def test_step_is_converged(scn, case, scheme):
    """Halving the fine step moves every Figure 8 metric by < 1 %."""
    base = scenario.load(SCENARIOS / f"{scn}.toml")
    fine = scenario.load(SCENARIOS / f"{scn}.toml", [f"run.substeps={2 * base.run.substeps}"])
    m1 = _run(base, case=case, scheme=scheme).metrics
    m2 = _run(fine, case=case, scheme=scheme).metrics
    for key in FIGURE8_KEYS:
        assert abs(m1[key] - m2[key]) < 0.01 * abs(m2[key]), key


def test_same_seed_same_run_every_step(test_c):
    a = _run(test_c, case="s3", scheme="B", seed=11, duration_s=20.0).trajectory
    b = _run(test_c, case="s3", scheme="B", seed=11, duration_s=20.0).trajectory
    c = _run(test_c, case="s3", scheme="B", seed=12, duration_s=20.0).trajectory
    for key in a:
        diff = np.flatnonzero(~((a[key] == b[key]) | (np.isnan(a[key]) & np.isnan(b[key]))).reshape(len(a["t"]), -1).all(axis=1))
        assert diff.size == 0, f"{key} differs first at step {diff[0] if diff.size else None}"
    assert not np.array_equal(a["W_m_norm"], c["W_m_norm"])


def test_remote_samples_are_exactly_the_delayed_ones(test_b):
    """With a constant d2 = 0.2 s the follower's e_s uses q_m from exactly 200 ticks earlier."""
    sc = scenario.load(SCENARIOS / "test_b.toml", ["delay.d2=constant:0.2", "delay.d1=constant:0.1"])
    traj = _run(sc, case="s2", scheme="B", duration_s=3.0).trajectory
    lag = 200
    np.testing.assert_array_equal(traj["age2"][lag:], 0.2)
    assert np.all(np.isnan(traj["age2"][:lag]))
    np.testing.assert_array_equal(traj["e_s"][lag:], sc.coupling.k_g * traj["q_m"][:-lag] - traj["z_s"][lag:])
    np.testing.assert_array_equal(traj["e_s"][:lag], -traj["z_s"][:lag])  # empty delay line outputs zero
    np.testing.assert_array_equal(traj["age1"][100:], 0.1)


def test_history_held_at_initial_state(test_b):
    sc = scenario.load(SCENARIOS / "test_b.toml", ["delay.history=initial", "delay.d2=constant:0.2"])
    traj = _run(sc, case="s2", scheme="B", duration_s=1.0).trajectory
    np.testing.assert_array_equal(traj["e_s"][:200], traj["q_m"][0] - traj["z_s"][:200])


def test_a_run_without_reports_has_the_same_other_metrics(test_b):
    """simulate(reports=False), what a study's run does when no metric of it is in REPORTS: the
    trajectory and every other metric as with them."""
    sc = scenario.load(SCENARIOS / "test_b.toml", ["link.loss_d2=bernoulli:p=0.05"])
    rs = system.spec(sc, case="s2", scheme="B", duration_s=2.0)
    full, lean = runner.simulate(rs), runner.simulate(rs, reports=False)
    assert set(full.metrics) - set(lean.metrics) == set(runner.REPORTS)
    assert lean.metrics == {k: v for k, v in full.metrics.items() if k not in runner.REPORTS}
    for key, value in full.trajectory.items():
        assert np.array_equal(value, lean.trajectory[key], equal_nan=True), key
    assert lean.link_series is None
