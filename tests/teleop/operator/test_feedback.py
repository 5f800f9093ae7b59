"""The gamepad's rumble (teleop/operator/feedback.py): an alert at a safe stop, at the link's
return and as a contact begins, else in proportion to the arm's torque, and nothing proportional over an alert."""

import pytest

from teleop.operator.feedback import CONTACT, EFFECT_MS, PERIOD_S, RECOVERED, STOP, Rumble, touching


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


def test_a_contact_rumbles_once_as_it_begins_and_plays_out():
    r = Rumble(4.0)
    assert r.step(0.0, "ok", (0.0, 0.0), touching=True) == CONTACT
    for t in (0.1, 0.2):                                                  # held in contact: once, played out
        assert r.step(t, "ok", (2.0, 0.0), touching=True) is None
    assert r.step(0.25, "ok", (2.0, 0.0), touching=True) == (0.5, 0.5, EFFECT_MS)
    assert r.step(0.3, "ok", (2.0, 0.0)) is None                          # clear again
    assert r.step(0.35, "ok", (2.0, 0.0), touching=True) == CONTACT       # a new contact
    assert touching({"course": {"contact_N": 3.0}}) and not touching({"course": None}) and not touching({})
