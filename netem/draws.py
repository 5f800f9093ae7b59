"""Counter-based random draws: what every random decision of the link is made of.

The uniform draws of message `seq` are a hash of (seed, stream, seq, draw): they depend on nothing
but the seed and the message, not on timing, so the proxy and the in-process runner draw alike
and a profile change keeps the random stream continuous (the FIELD_NOTES lesson from tc netem).
Used by the loss models (netem/loss.py: draws 0, 1) and the impairments (netem/impair.py: 2-5).
"""

import numpy as np

from teleop.kernels.jit import kernel


@kernel
def _mix(x):
    """splitmix64's finaliser on a uint64."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


@kernel
def uniform(seed, stream, seq, draw):
    """A U[0, 1) draw determined by (seed, stream, seq, draw) alone."""
    golden = np.uint64(0x9E3779B97F4A7C15)
    x = _mix(np.uint64(seed) * golden + np.uint64(stream))
    x = _mix(x ^ (np.uint64(seq) * golden))
    x = _mix(x + np.uint64(draw) * golden)
    return (x >> np.uint64(11)) * (1.0 / 9007199254740992.0)
