"""Per-message scheduling of one direction of the link, shared by the proxy and the in-process runner.

A message sent at s (integer ns of simulation time) is released at s + d(s), never earlier than
the message before it (FIFO: with |ḋ| < 1 that never binds except for rounding, and it is what
keeps a profile change from overtaking queued messages).
"""

from numba import njit

from netem.profiles import delay_at

NS = 1_000_000_000


@njit(cache=True)
def release_ns(send_ns, code, params, knots_t, knots_d, prev_release_ns):
    """Release time (ns) of a message sent at send_ns through the profile; FIFO after prev."""
    d = delay_at(code, params, knots_t, knots_d, send_ns * 1e-9)
    rel = send_ns + int(round(d * 1e9))
    return rel if rel > prev_release_ns else prev_release_ns
