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


def _held_into_a_dropout(path: Path, let_go_s: float) -> str:
    """A person's drive as a stream to replay: full forward from 1 s, let go at let_go_s (the hands
    off at the stop, as the safety rules do, and not back on)."""
    from teleop.operator import stream
    from teleop.operator.safety import Hands, Sample

    out = stream.StreamWriter(path / stream.FILE_NAME)
    for j in range(12_000):
        t = j * 1e-3
        on = 1.0 <= t < let_go_s
        out.add(t, Hands(on, "engaged" if on else "released", Sample(t, (0.0, -1.0 if on else 0.0), (), on)),
                (1.0, 0.0) if on else (0.0, 0.0), (np.nan, np.nan))
    out.close()
    return f'operator.source="replay:{path}"'


@pytest.mark.parametrize("scheme", ["pd", "B"])
def test_with_hands_on_the_device_the_leader_stops_with_the_robot_and_the_return_drives_nothing(tmp_path, scheme):
    """Driving full forward into a 2 s dropout, the hands off at the stop: the leader's picture of
    the robot ramps to rest with it, the device comes back to neutral during the stop, and from the
    link's return the robot's command k_g q_m stays at rest. The robot itself: at rest under P+d;
    under the paper's adaptive law its weights, frozen since the stop at what driving taught them,
    push it at up to 0.06 m/s until they unlearn it (docs/operator.md)."""
    hands = _held_into_a_dropout(tmp_path, 3.8)
    ov = ['link.dropouts=[["both", 3.5, 2.0]]', hands]
    rs = system.spec(scenario.load(TEST_B, ov), "s0", scheme, 1, 12.0)
    assert system.supervision(rs, "leader").stop_to_zero == 1.0
    assert system.supervision(system.spec(scenario.load(TEST_B), "s0", scheme, 1, 1.0), "leader").stop_to_zero == 0.0
    result = runner.simulate(rs)
    tr = result.trajectory
    t, v, q_m = np.arange(len(tr["v_s"])) * 1e-3, tr["v_s"][:, 0], tr["q_m"][:, 0]
    leader = [e for e in result.metrics["events"] if e["site"] == "leader"]
    stop, back = next(e["t"] for e in leader if e["to"] == "safe_stop"), next(e["t"] for e in leader if e["to"] == "recovering")
    assert v[t < stop].max() > 0.5                                  # it drove
    k_g = rs.scenario.coupling.k_g
    # Held where it was, the device stood 0.2 rad (0.2 m/s of command) off neutral at the return.
    assert abs(q_m[np.searchsorted(t, back)]) < 0.02               # the device back at neutral by the return
    assert np.abs(k_g * tr["used2"][t >= back, 0]).max() < 0.03    # the robot's command at rest from then on
    assert np.abs(v[t >= back]).max() < (0.01 if scheme == "pd" else 0.07)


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
