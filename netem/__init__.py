"""The network emulator: delay profiles, FIFO release and the proxy process."""

import teleop  # noqa: F401  (first: it keys the kernel cache to the sources)
