"""A host's clocks for a RunClock (teleop/net/clock.py), moved by hand in tests."""


class HandClocks:
    """Monotonic time moved by hand (`mono`, ns), and a wall clock that follows it plus `step`
    (what NTP or a person may do to it mid-run)."""

    def __init__(self, mono_ns: int = 5_000_000_000):
        self.mono, self.step = mono_ns, 0

    def mono_ns(self) -> int:
        return self.mono

    def wall_ns(self) -> int:
        return 1_800_000_000_000_000_000 + self.mono + self.step
