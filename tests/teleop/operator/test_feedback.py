"""The gamepad's rumble (teleop/operator/feedback.py): an alert at a safe stop and at the link's
return, else in proportion to the arm's torque, and nothing proportional over an alert."""

import pytest

from teleop.operator.feedback import EFFECT_MS, PERIOD_S, RECOVERED, STOP, Rumble


def test_the_rumble_follows_the_torque_every_period_and_alerts_at_a_stop_and_a_return():
    r = Rumble(4.0)
    assert r.step(0.0, "ok", (2.0, 0.0)) == (0.5, 0.5, EFFECT_MS)        # half the clamp: half the rumble
    assert r.step(0.05, "ok", (4.0, 0.0)) is None                        # within the period
    assert r.step(PERIOD_S, "ok", (0.0, 8.0)) == (1.0, 1.0, EFFECT_MS)   # over the clamp: full, no more
    assert r.step(0.2, "ok", (0.01, 0.0)) is None                        # below K_MIN: still
    assert r.step(0.31, "safe_stop", (4.0, 0.0)) == STOP
    for t in (0.35, 0.5, 0.9):                                            # the alert plays out
        assert r.step(t, "safe_stop", (4.0, 0.0)) is None
    assert r.step(0.91, "safe_stop", (4.0, 0.0)) == (1.0, 1.0, EFFECT_MS)
    assert r.step(1.0, "recovering", (4.0, 0.0)) == RECOVERED
    assert r.step(1.1, "recovering", (4.0, 0.0)) is None
    assert r.step(1.2, "ok", (2.0, 2.0))[0] == pytest.approx(2 ** 0.5 / 2)   # the norm of τ_h
