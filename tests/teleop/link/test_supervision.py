"""Link supervision (teleop/link/supervision.py) on real runs: bridging, safe stop, recovery, losses."""

from pathlib import Path

import numpy as np
import pytest

from netem.loss import GILBERT_ELLIOTT, STREAMS, loss_mask, parse_link, parse_loss
from netem.profiles import ProfileError
from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.link import supervision
from teleop.runners import inprocess as runner

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
TEST_B = SCENARIOS / "test_b.toml"


def _run(dropouts, duration=12.0, extra=()):
    ov = ["link.dropouts=[" + ", ".join(f'["{w}", {s}, {d}]' for w, s, d in dropouts) + "]", *extra]
    rs = system.spec(scenario.load(TEST_B, ov), "s2", "B", 1, duration)
    return rs, runner.simulate(rs)


def test_kalman_predicts_a_constant_acceleration_signal():
    rs = system.spec(scenario.load(TEST_B), "s2", "B", 1, 1.0)
    par = system.supervision(rs, "follower")
    sup, kf = supervision.new_state(par)
    a = np.array([0.8, -1.5])
    for k in range(200):
        t = k * 1e-3
        supervision.note_sample(sup, kf, par, k, t, t, np.concatenate([0.5 * a * t * t, a * t]))
    out = np.empty(4)
    t = 0.199 + 0.1
    supervision.kalman_predict(kf, t, out)
    np.testing.assert_allclose(out, np.concatenate([0.5 * a * t * t, a * t]), atol=2e-4)


@pytest.mark.parametrize("gap", [0.02, 0.1])
def test_brief_dropouts_are_bridged_without_a_safe_stop(gap):
    _, r = _run([("both", 5.0, gap)])
    for site in ("leader", "follower"):
        s = r.metrics["supervision"][site]
        assert s["safe_stops"] == 0 and s["time_in_state_s"]["safe_stop"] == 0.0, (site, s)
        assert s["longest_bridge_s"] > 0.0, (site, s)
        if gap == 0.1:  # over the 100 ms gap the estimate beats holding the last sample by 2x or more
            assert s["bridge_rmse"] <= 0.5 * s["hold_rmse"], (site, s)
    assert [e["to"] for e in r.metrics["events"]] == ["bridging", "ok", "bridging", "ok"]


def test_a_long_dropout_stops_the_robot_safely_and_recovers_without_a_jump():
    rs, r = _run([("both", 8.0, 0.6)])
    tr, sv = r.trajectory, rs.scenario.supervision
    period = rs.period_ns * 1e-9
    ev = [e for e in r.metrics["events"] if e["site"] == "follower"]
    assert [e["to"] for e in ev] == ["bridging", "safe_stop", "recovering", "ok"], ev
    t_stop, t_rec, t_ok = ev[1]["t"], ev[2]["t"], ev[3]["t"]
    j_stop = int(round(t_stop / period))
    # The stop comes within stop_after of the last sample's arrival, plus one exchange period.
    held = np.arange(len(tr["t"])) - np.rint(tr["age2"] / period)
    arrivals = np.flatnonzero(np.diff(held[:j_stop]) != 0) + 1
    t_last = tr["t"][arrivals[-1]]
    assert t_stop - t_last <= sv.stop_after_s + period + 1e-9
    # The robot comes to rest within the stated deceleration time v / decel (each channel).
    for i, decel in ((0, sv.decel_v_mps2), (1, sv.decel_w_radps2)):
        v0 = abs(tr["v_s"][j_stop, i])
        below = j_stop + np.flatnonzero(np.abs(tr["v_s"][j_stop:, i]) < 0.05)[0]
        assert tr["t"][below] - t_stop <= v0 / decel + 0.05, (i, v0)
    assert r.metrics["supervision"]["follower"]["safe_stops"] == 1
    # Recovery: the commanded velocity k_g q_m ramps back at the bounded rate, no jump.
    k_g = rs.scenario.coupling.k_g
    cmd = k_g * tr["used2"][:, :2]
    a, b = int(round(t_rec / period)) - 1, int(round(t_ok / period)) + 100
    steps = np.abs(np.diff(cmd[a:b], axis=0)).max(axis=0)
    clean = np.abs(np.diff(cmd[1000:7000], axis=0)).max(axis=0)  # ordinary motion, before the gap
    bound = np.maximum(np.array([sv.decel_v_mps2, sv.decel_w_radps2]) * period, clean)
    assert np.all(steps <= bound * (1 + 1e-9)), (steps, bound)
    # The leader alerted (safe stop) and held the device with extra damping.
    lev = [e for e in r.metrics["events"] if e["site"] == "leader"]
    assert "safe_stop" in [e["to"] for e in lev] and lev[-1]["to"] == "ok"


def test_losses_are_seeded_reproducible_and_independent_per_direction():
    rs = system.spec(scenario.load(TEST_B, ['link.loss_d1="ge:p=0.05,r=0.3"', 'link.loss_d2="bernoulli:p=0.1"']),
                     "s2", "B", 3, 10.0)
    link = system.link(rs)
    masks = {}
    for d in ("d1", "d2"):
        code, params, windows = link.loss(d).compiled()
        m1 = loss_mask(code, params, link.seed, STREAMS[d], windows, rs.n_ticks, rs.period_ns)
        m2 = loss_mask(code, params, link.seed, STREAMS[d], windows, rs.n_ticks, rs.period_ns)
        np.testing.assert_array_equal(m1, m2)
        masks[d] = m1
    assert abs(masks["d2"].mean() - 0.1) < 0.02
    # Gilbert-Elliott: stationary loss p/(p+r) = 0.143, in bursts of mean length 1/r = 3.3.
    assert abs(masks["d1"].mean() - 0.05 / 0.35) < 0.04
    runs = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], masks["d1"].astype(int), [0]]))))[::2]
    assert 2.3 < runs.mean() < 4.5
    assert not np.array_equal(masks["d1"][:1000], masks["d2"][:1000])
    code, params, windows = link.loss("d2").compiled()
    other = loss_mask(code, params, link.seed + 1, STREAMS["d2"], windows, rs.n_ticks, rs.period_ns)
    assert not np.array_equal(other, masks["d2"])


def test_bad_loss_and_link_specs_are_refused_with_the_reason():
    for spec, words in (("ge:p=0.1", "ge needs r"), ("bernoulli:p=2", "not a probability"),
                        ("gauss:p=0.1", "unknown model"), ("bernoulli:q=0.1", "unknown option")):
        with pytest.raises(ProfileError, match=words):
            parse_loss(spec)
    with pytest.raises(ProfileError, match="cannot read"):
        parse_link("constant:0.2;wobble=3", "d1", 10.0)
    with pytest.raises(ProfileError, match="unknown jitter '3'"):
        parse_link("constant:0.2;jitter=3", "d1", 10.0)
    delay, loss, _ = parse_link("constant:0.2;loss=ge:p=0.01,r=0.3;dropout=5:0.6", "d2", 10.0)
    assert delay.at(1.0) == 0.2 and loss.code == GILBERT_ELLIOTT and loss.dropouts == ((5.0, 0.6),)
    with pytest.raises(scenario.ScenarioError, match="dropouts"):
        scenario.load(TEST_B, ['link.dropouts=[["d3", 1.0, 0.5]]'])


def test_lockstep_with_losses_and_dropouts_equals_in_process_events_included(tmp_path):
    ov = ['link.dropouts=[["d2", 3.0, 0.6], ["d1", 5.0, 0.1]]', 'link.loss_d1="bernoulli:p=0.05"',
          'link.loss_d2="ge:p=0.02,r=0.4"']
    rs = system.spec(scenario.load(TEST_B, ov), "s2", "B", 1, 8.0)
    m = launch(rs, TEST_B, ov, "lockstep", tmp_path / "run", direct=False, force=False, progress=False)
    ref = runner.simulate(rs)
    got = dict(np.load(tmp_path / "run" / "trajectory.npz"))
    for key, value in ref.trajectory.items():
        np.testing.assert_array_equal(got[key], value, err_msg=key)
    assert m["events"] == ref.metrics["events"] and len(m["events"]) >= 6
    assert m["supervision"] == ref.metrics["supervision"]
    assert m["link"]["d1"]["dropped"] > 0 and m["link"]["d2"]["dropped"] > 0
