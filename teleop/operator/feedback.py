"""What the operator feels through a gamepad: one rumble pattern for the page's Gamepad API
(`vibrationActuator.playEffect("dual-rumble", ...)`) and an evdev device's force feedback
(FF_RUMBLE), both driven from the leader's status (teleop/operator/live.py).

| when                                             | effect: strong, weak, duration |
|--------------------------------------------------|--------------------------------|
| the link goes into safe stop                     | 1, 1, 600 ms: a long full one  |
| the link leaves safe stop                        | 0, 0.5, 200 ms: a short weak one |
| a contact begins (a course's obstacle at the pose the leader sees) | 1, 0.3, 250 ms: a short strong one |
| else every PERIOD_S, k = ‖τ_h‖ / τ_max > K_MIN   | k, k, 120 ms                   |

k is the arm's torque (teleop/operator/hand.py) over its clamp: what the hand holds against,
which at rest balances the torque the device renders, so the rumble is the feedback force in
proportion. A pad has no actuator that pushes back; a rumble is the nearest it can render. A new
effect replaces the one playing on both APIs, so nothing proportional starts while an alert's
effect still plays.
"""

import math

PERIOD_S = 0.1           # a proportional effect this often: each outlasts it (EFFECT_MS), no gap
EFFECT_MS = 120
K_MIN = 0.02             # below this the pad stays still (a few per cent of τ_max: nothing felt)
STOP = (1.0, 1.0, 600)
RECOVERED = (0.0, 0.5, 200)
CONTACT = (1.0, 0.3, 250)


class Rumble:
    """The pattern above, stepped with the leader's status; pure (the caller plays the effects)."""

    def __init__(self, tau_max: float):
        self.tau_max = float(tau_max)
        self.link = "ok"
        self.touching = False
        self.next_s = -math.inf   # no proportional effect before this [s, the leader's clock]

    def step(self, t_s: float, link: str, tau_h, touching: bool = False) -> tuple[float, float, int] | None:
        """The effect to play now, (strong, weak, duration ms) with magnitudes in [0, 1], or None;
        touching: a course's obstacle is in contact at the pose the leader sees."""
        was, self.link = self.link, link
        began, self.touching = touching and not self.touching, touching
        if link == "safe_stop" and was != "safe_stop":
            effect = STOP
        elif was == "safe_stop" and link != "safe_stop":
            effect = RECOVERED
        elif began:
            effect = CONTACT
        elif t_s >= self.next_s:
            k = min(1.0, math.hypot(tau_h[0], tau_h[1]) / self.tau_max)
            self.next_s = t_s + PERIOD_S
            return (k, k, EFFECT_MS) if k > K_MIN else None
        else:
            return None
        self.next_s = t_s + effect[2] * 1e-3   # the alert plays out
        return effect


def touching(status: dict) -> bool:
    """Whether the leader's status (teleop/operator/live.py) has a course's obstacle in contact."""
    course = status.get("course")
    return course is not None and course["contact_N"] > 0
