"""What the operator's input may do: the enable (dead-man), the input timeout and the rule that
nothing restarts by itself after a safe stop.

A source hands `Safety` timestamped samples (`offer`); at each leader tick `step` says whether the
hands are on the device, and `command` turns that into the intended position q_d:

| situation at the tick                                   | hands | q_d          | reason    |
|---------------------------------------------------------|-------|--------------|-----------|
| no sample yet                                           | off   | neutral      | no input  |
| newest sample older than timeout_s                      | off   | neutral      | timeout   |
| the link is in safe stop                                | off   | neutral      | safe stop |
| enable released                                         | off   | neutral      | released  |
| enable held since a timeout, a safe stop or the start   | off   | neutral      | re-arm    |
| enable held, pressed anew since any of those            | on    | from the axes| engaged   |

Hands off is at once, the same tick: q_d goes to the neutral position (0, 0), where the arm's
spring returns the device and the follower's velocity reference k_g q_m goes to zero (the robot
is commanded to stop). A sample older than the timeout is never applied, however it arrives: a
late burst of queued input cannot move the robot. A sample older than the newest one offered is
dropped (out of order). Only a release seen after the stop or the timeout, then a press, re-engages:
holding enable through a dropout does not restart the robot when the link returns, and a source
that starts with enable held must see it released first.

Times are seconds on the leader's clock (a source stamps its samples on it); the rules hold for
any clock that does not run backward.
"""

import math
from dataclasses import dataclass

from teleop.operator import OperatorError
from teleop.operator.mapping import Mapping

NEUTRAL = (0.0, 0.0)
REASONS = ("no input", "timeout", "safe stop", "released", "re-arm", "engaged")


@dataclass(frozen=True)
class Sample:
    """One reading of a source."""

    t_s: float                     # s  input time, on the leader's clock
    axes: tuple[float, ...]        # -  the device's axes, each in [−1, 1]
    buttons: tuple[bool, ...]      # -  the device's buttons, held or not
    enable: bool                   # -  the enable (dead-man) held
    # ms since the epoch: when the input was read, on the wall clock of the machine that read it
    # (the page's, the device's kernel's); NaN where unknown. Only the input latency reads it.
    wall_ms: float = math.nan


@dataclass(frozen=True)
class Hands:
    """Whether the operator's intent reaches the device at a tick, and why."""

    engaged: bool
    reason: str            # one of REASONS
    sample: Sample | None  # the newest sample offered (engaged: the one applied)


class Safety:
    """The enable, the input timeout and the re-arm rule of the table above."""

    def __init__(self, timeout_s: float):
        if not timeout_s > 0:
            raise OperatorError(f"[operator] timeout_s must be positive, got {timeout_s}")
        self.timeout_s = float(timeout_s)
        self.newest: Sample | None = None
        self.needs_release = True   # a release must be seen before the first engagement

    def offer(self, sample: Sample) -> bool:
        """Take a sample unless an equally new or newer one was offered before; whether taken."""
        if self.newest is not None and sample.t_s <= self.newest.t_s:
            return False
        self.newest = sample
        return True

    def step(self, now_s: float, link_stopped: bool) -> Hands:
        """The hands at time now_s; link_stopped: the leader's link supervisor is in safe stop."""
        s = self.newest
        if s is None:
            return Hands(False, "no input", None)
        if now_s - s.t_s > self.timeout_s:
            reason = "timeout"
        elif link_stopped:
            reason = "safe stop"
        elif not s.enable:
            self.needs_release = False
            return Hands(False, "released", s)
        elif self.needs_release:
            return Hands(False, "re-arm", s)
        else:
            return Hands(True, "engaged", s)
        # A timeout or a stop with enable held: the next engagement needs a release first.
        self.needs_release = self.needs_release or s.enable
        return Hands(False, reason, s)


def command(hands: Hands, mapping: Mapping) -> tuple[float, float]:
    """q_d [rad] for the tick: the mapped axes when engaged, else the neutral position."""
    return mapping.q_d(hands.sample.axes) if hands.engaged else NEUTRAL
