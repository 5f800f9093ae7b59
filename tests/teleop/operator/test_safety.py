"""The enable, the input timeout and no restart after a safe stop (teleop/operator/safety.py)."""

from hypothesis import given, strategies as st

from teleop.config import scenario
from teleop.operator.safety import NEUTRAL, Safety, Sample, command

SCENARIOS = scenario.Path(__file__).resolve().parents[3] / "scenarios"
MAPPING = scenario.load(SCENARIOS / "paper.toml").operator_mapping()
FORWARD = (0.0, -1.0)


def sample(t, enable, axes=FORWARD):
    return Sample(t, axes, (False,) * 5 + (enable,), enable)


def test_enable_must_be_released_once_then_held_to_drive():
    s = Safety(0.1)
    assert s.step(0.0, False).reason == "no input"
    s.offer(sample(0.00, True))                          # held from the start: not a press
    assert s.step(0.01, False).reason == "re-arm"
    s.offer(sample(0.02, False))
    assert s.step(0.02, False).reason == "released"
    s.offer(sample(0.03, True))
    hands = s.step(0.03, False)
    assert hands.engaged and command(hands, MAPPING) == (1.0, 0.0)
    s.offer(sample(0.04, False))                         # released: hands off the same tick
    hands = s.step(0.04, False)
    assert not hands.engaged and command(hands, MAPPING) == NEUTRAL


def engaged_at(t):
    s = Safety(0.1)
    s.offer(sample(t - 0.02, False))
    assert s.step(t - 0.02, False).reason == "released"
    s.offer(sample(t - 0.01, True))
    assert s.step(t - 0.01, False).engaged
    return s


def test_no_input_for_the_timeout_is_hands_off_and_a_late_input_is_never_applied():
    s = engaged_at(1.0)
    assert s.step(1.085, False).engaged                  # the input 95 ms old: still fresh
    assert s.step(1.095, False).reason == "timeout"      # 105 ms old
    # A queued input arrives late (0.3 s old): newer than the last, but older than the timeout.
    assert s.offer(sample(1.2, True))
    assert s.step(1.5, False).reason == "timeout"
    # Fresh input again with enable still held: no restart until a release and a press.
    s.offer(sample(1.6, True))
    assert s.step(1.6, False).reason == "re-arm"
    s.offer(sample(1.61, False))
    s.step(1.61, False)
    s.offer(sample(1.62, True))
    assert s.step(1.62, False).engaged


def test_an_input_out_of_order_is_dropped():
    s = engaged_at(1.0)
    assert not s.offer(sample(0.5, False)) and not s.offer(sample(0.99, False))
    assert s.step(1.0, False).engaged


def test_after_a_safe_stop_the_robot_stays_stopped_until_enable_is_pressed_anew():
    s = engaged_at(1.0)
    assert s.step(1.0, True).reason == "safe stop"
    for k in range(1, 50):                               # the link returns, enable held throughout
        s.offer(sample(1.0 + 0.01 * k, True))
        assert not s.step(1.0 + 0.01 * k, k < 20).engaged
    s.offer(sample(1.5, False))
    assert s.step(1.5, False).reason == "released"
    s.offer(sample(1.51, True))
    assert s.step(1.51, False).engaged


def test_a_press_during_the_stop_does_not_count():
    s = engaged_at(1.0)
    s.offer(sample(1.01, False))
    assert s.step(1.01, True).reason == "safe stop"
    s.offer(sample(1.02, True))                          # pressed while still stopped
    assert s.step(1.02, True).reason == "safe stop"
    assert s.step(1.03, False).reason == "re-arm"        # the link back: that press does not engage


events = st.lists(st.tuples(st.floats(0.0, 0.25), st.booleans(), st.booleans(), st.booleans()), max_size=60)


@given(events)
def test_engaged_only_on_fresh_held_input_on_a_live_link_pressed_since_the_last_stop(evs):
    """Against an oracle of the rules: each event is (time step, a new sample?, its enable, link
    stopped), then a tick. Engaged ⇔ the newest sample is fresh, enable held, the link live, and a
    tick saw the release (fresh, link live) since the last tick that stopped or timed out with
    enable held, or since the start."""
    s, t, newest, released_since_bad = Safety(0.1), 0.0, None, False
    for dt, new, enable, stopped in evs:
        t += dt
        if new:
            taken = newest is None or t > newest.t_s
            assert s.offer(sample(t, enable)) == taken
            newest = sample(t, enable) if taken else newest
        hands = s.step(t, stopped)
        fresh = newest is not None and t - newest.t_s <= 0.1
        if newest is not None and (not fresh or stopped) and newest.enable:
            released_since_bad = False
        elif fresh and not stopped and not newest.enable:
            released_since_bad = True
        want = fresh and not stopped and newest.enable and released_since_bad
        assert hands.engaged == want, (t, hands)
        assert command(hands, MAPPING) == (MAPPING.q_d(newest.axes) if want else NEUTRAL)
