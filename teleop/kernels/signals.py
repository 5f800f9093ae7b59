"""Signal primitives shared by both sites: the smoothed sign and piecewise-constant input windows.

The paper's sgn(.) appears in the Coulomb friction of both plants and in the robust terms
δ sgn(r) of (14)-(15). A hard sign makes a fixed-step integrator chatter, so every sgn here is
tanh(x/ε) with the ε stated in the scenario (SPEC §6).
"""

import math

import numpy as np

from teleop.kernels.jit import kernel


@kernel(inline="always")
def smooth_sign(x, eps):
    """tanh(x/ε): sgn(x) smoothed over a band of half-width ε (same unit as x)."""
    return math.tanh(x / eps)


@kernel(inline="always")
def smooth_sign_slope(x, eps):
    """d/dx tanh(x/ε) = sech²(x/ε)/ε, used by the linearly implicit step."""
    s = math.tanh(x / eps)
    return (1.0 - s * s) / eps


@kernel(inline="always")
def window_value(windows, t):
    """Piecewise-constant 2-vector input at time t, returned as a pair.

    windows: (n, 4) rows [t_start_s, t_end_s, value_1, value_2]; the value holds on the open
    interval t_start < t < t_end (the paper writes "t > 6 & t < 10") and is zero elsewhere.
    """
    out0 = 0.0
    out1 = 0.0
    for i in range(windows.shape[0]):
        if windows[i, 0] < t < windows[i, 1]:
            out0 += windows[i, 2]
            out1 += windows[i, 3]
    return out0, out1


@kernel(inline="always")
def held_value(rows, t):
    """The 2-vector a sequence of disjoint rows [t_start_s, t_end_s, value_1, value_2], sorted by
    t_start, holds at time t (on the open interval, as window_value), zero outside them; a pair.
    A binary search: a recorded signal has one row per exchange tick (10⁵ rows for 100 s)."""
    lo, hi = 0, rows.shape[0]
    while lo < hi:   # the first row starting at or after t
        mid = (lo + hi) // 2
        if rows[mid, 0] < t:
            lo = mid + 1
        else:
            hi = mid
    if lo > 0 and t < rows[lo - 1, 1]:
        return rows[lo - 1, 2], rows[lo - 1, 3]
    return 0.0, 0.0
