"""A live source whose samples a test sets (teleop/operator/sources.py's LiveSource): what a
device's thread would hand over; what the leader shows it is kept."""


class Scripted:
    """A source whose samples this test sets: what a device's thread would hand over."""

    def __init__(self):
        self.next, self.shown, self.closed = None, [], False

    def start(self, clock):
        self.clock = clock

    def poll(self):
        sample, self.next = self.next, None
        return sample

    def show(self, status):
        self.shown.append(status)

    def close(self):
        self.closed = True
