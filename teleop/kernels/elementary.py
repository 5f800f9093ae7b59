"""tanh in arithmetic, for the FLNN's hidden layer: σ = tanh(Vᵀ x̄) of (7).

libm's tanh is a call that LLVM can neither inline nor vectorize, and it was 46 % of the
compiled run (docs/performance.md), two thirds of it in the hidden layers (10 neurons per site and
fine step). This one is plain arithmetic, so the loop over the neurons compiles to vector
instructions. Its code is IEEE operations without fused multiply-adds (the kernels are compiled
without fastmath), whose results do not depend on the vector width; libm picks its code by the
CPU's features (glibc's `__expm1_fma` here).
The smoothed signs (teleop/kernels/signals.py) keep math.tanh: one at a time, a call is as fast,
and inlining this at each of them made the kernels' compilation a third longer (measured).

The forms are Cephes' (S. L. Moshier, *Methods and Programs for Mathematical Functions*, 1989;
the Cephes library's tanh.c and exp.c):
- |x| < 0.625: x + x³ P(x²)/Q(x²), a rational minimax form;
- otherwise: 1 − 2/(e^{2|x|} + 1), with e^y = 2ⁿ (q + p)/(q − p) after reducing y = n ln 2 + r
  (|r| ≤ ln 2 / 2; p = r P(r²), q = Q(r²)), so that both parts of a division are formed first
  and one division serves;
- |x| > 20 is taken as 20, whose tanh is 1 in float64.
Both forms are computed and one is selected, so the loop has no branch to stop vectorization.
Measured against math.tanh (tests/teleop/kernels/test_elementary.py): at most 2 ulp apart, ±0,
±inf and NaN as math.tanh gives them.
"""

import math

import numpy as np

from teleop.kernels.jit import kernel

SMALL = 0.625   # below: the rational form; at or above: the exponential one
CLAMP = 20.0    # tanh(20) rounds to 1 in float64, and 2^58 (n at 2·20) is an exact int64 power of two
# x + x³ P(x²)/Q(x²), |x| < SMALL (Q's leading coefficient is 1)
_P0, _P1, _P2 = -9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3
_Q0, _Q1, _Q2 = 1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3
# e^r = (q + p)/(q − p), p = r EP(r²), q = EQ(r²), |r| ≤ ln 2 / 2
_EP0, _EP1, _EP2 = 1.26177193074810590878e-4, 3.02994407707441961300e-2, 9.99999999999999999910e-1
_EQ0, _EQ1, _EQ2, _EQ3 = 3.00198505138664455042e-6, 2.52448340349684104192e-3, 2.27265548208155028766e-1, 2.0
_LOG2E = 1.4426950408889634073599
_LN2_HI, _LN2_LO = 6.93145751953125e-1, 1.42860682030941723212e-6   # ln 2 in two parts: n·_LN2_HI is exact


@kernel(inline="always")
def tanh(x):
    """tanh(x) to within 2 ulp, branch-free (see the module's docstring)."""
    ax = abs(x)
    if ax > CLAMP:
        ax = CLAMP
    z = x * x
    # e^{2|x|} = 2ⁿ (q + p)/(q − p)
    y = 2.0 * ax
    n = math.floor(_LOG2E * y + 0.5)
    r = y - n * _LN2_HI - n * _LN2_LO
    rr = r * r
    p = r * ((_EP0 * rr + _EP1) * rr + _EP2)
    q = ((_EQ0 * rr + _EQ1) * rr + _EQ2) * rr + _EQ3
    two_n = float(np.int64(1) << np.int64(n))
    small = ax < SMALL
    # small: f = x³ P/Q, tanh = x + f; large: f = 2/(e^{2|x|} + 1), tanh|x| = 1 − f
    num = x * z * ((_P0 * z + _P1) * z + _P2) if small else 2.0 * (q - p)
    den = ((z + _Q0) * z + _Q1) * z + _Q2 if small else two_n * (q + p) + (q - p)
    f = num / den
    large = 1.0 - f
    out = x + f if small else (large if x > 0.0 else -large)
    return out if ax > 0.0 else x   # ±0 keeps its sign; NaN stays NaN
