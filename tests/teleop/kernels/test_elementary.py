"""The kernels' tanh (teleop/kernels/elementary.py) against math.tanh: within 2 ulp everywhere,
the special values as math.tanh gives them, odd, bounded, and compiled to vector instructions in
the FLNN's hidden layer."""

import math

import numba
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from teleop.kernels import elementary
from teleop.kernels.jit import KERNEL_OPTIONS, kernel

ULPS = 2


@kernel
def _tanh_all(xs, out):
    for i in range(xs.shape[0]):
        out[i] = elementary.tanh(xs[i])


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    """|got − want| in units of the spacing of floats at want (the smallest subnormal at 0)."""
    return np.abs(got - want) / np.spacing(np.abs(want)).clip(np.finfo(float).smallest_subnormal)


def _both(xs) -> tuple[np.ndarray, np.ndarray]:
    xs = np.asarray(xs, dtype=float)
    got = np.empty_like(xs)
    _tanh_all(xs, got)
    return got, np.array([math.tanh(x) for x in xs])


def test_within_two_ulp_on_dense_and_seeded_samples():
    """Both forms and the seam between them (|x| = 0.625), the saturation (|x| ≥ 19.1), tiny and
    subnormal arguments: 4 million points."""
    rng = np.random.default_rng(20261221)
    xs = np.concatenate([
        np.linspace(-1.0, 1.0, 1_000_001),                       # the rational form and the seam
        rng.uniform(-25.0, 25.0, 1_000_000),                     # the exponential form, saturation
        rng.normal(0.0, 1e-3, 500_000), rng.normal(0.0, 1e-150, 10_000),
        np.nextafter(elementary.SMALL, [-1.0, 1.0]), [elementary.SMALL, -elementary.SMALL],
        np.geomspace(1e-300, 30.0, 1_000_000), -np.geomspace(1e-300, 30.0, 500_000),
        [5e-324, -5e-324, 2.2250738585072014e-308, 19.0, 19.1, 20.0, 20.5, 22.0, 710.0, 1e308],
    ])
    got, want = _both(xs)
    worst = _ulps(got, want)
    assert worst.max() <= ULPS, f"{worst.max()} ulp at x = {xs[worst.argmax()]!r}"
    assert np.mean(got == want) > 0.6   # most are math.tanh's own bits


def test_special_values_as_math_tanh():
    xs = [0.0, -0.0, math.inf, -math.inf, math.nan]
    got, want = _both(xs)
    assert [math.copysign(1.0, g) for g in got[:2]] == [1.0, -1.0]   # ±0 keeps its sign
    np.testing.assert_array_equal(got[:4], want[:4])
    assert math.isnan(got[4])


@given(st.floats(allow_nan=False))
def test_any_float_within_two_ulp_odd_and_bounded(x):
    got, want = _both([x, -x])
    assert _ulps(got, want).max() <= ULPS, x
    assert got[1] == -got[0] and -1.0 <= got[0] <= 1.0


def test_a_loop_of_tanh_is_vectorised():
    """A loop of tanh (the FLNN's hidden layer) compiled as the kernels are, uncached so that its
    code can be read: vector divisions (x86 divpd, Arm fdiv v), where a libm call would be a call
    per neuron."""
    fresh = numba.njit(**{**KERNEL_OPTIONS, "cache": False})(_tanh_all.py_func)
    xs = np.linspace(-3.0, 3.0, 10)
    fresh(xs, np.empty_like(xs))
    asm = next(iter(fresh.inspect_asm().values()))
    assert "divpd" in asm or "fdiv\tv" in asm or "fdiv v" in asm, "the loop of tanh was not vectorised"
