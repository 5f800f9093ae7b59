"""Time within a run: the wall clock read once, then a monotonic clock.

The processes of a run agree on its start by wall clock (the leader announces it; hosts agree
within their clock difference, CLOCK_SKEW_NS). Within the run, every judgement of time (is a
sample from the future, is a held message due) is made on a monotonic clock, so a wall clock
that NTP (or a person) steps mid-run changes none of them. `RunClock.now_ns` is that clock in
wall-clock units: the wall clock as it read when the RunClock was made, advanced by the monotonic
clock since. `offset_ns` is how far the wall clock has moved away from it since (a step, or a
slew): what a reader of the wall-stamped outputs needs to know, and what the proxy reports.
"""

import time
from collections.abc import Callable


class RunClock:
    """wall_ns, mono_ns: the clocks read (time.time_ns and time.monotonic_ns; injectable, so a
    test can step the wall clock without touching the host's)."""

    def __init__(self, wall_ns: Callable[[], int] = time.time_ns, mono_ns: Callable[[], int] = time.monotonic_ns):
        self.wall_ns, self.mono_ns = wall_ns, mono_ns
        self._mono0 = mono_ns()
        self._wall0 = wall_ns()

    def now_ns(self) -> int:
        """The run's clock [ns, wall-clock units]: never steps."""
        return self._wall0 + (self.mono_ns() - self._mono0)

    def offset_ns(self) -> int:
        """The wall clock minus the run's clock now [ns]: 0 until the wall clock is stepped."""
        return self.wall_ns() - self.now_ns()

    def from_wall(self, wall_ns: int) -> int:
        """A wall-clock time (read just now, or announced by another process) on the run's clock."""
        return wall_ns - self.offset_ns()

    def mono_at(self, run_ns: int) -> int:
        """The monotonic clock's reading when the run's clock reads run_ns (a deadline to pace by)."""
        return self._mono0 + (run_ns - self._wall0)
