"""The smoothed sign, its slope and the piecewise-constant input windows."""

import numpy as np
import pytest
from hypothesis import given, strategies as st

from teleop.kernels import signals


def test_smooth_sign():
    eps = 1e-3
    assert signals.smooth_sign(0.0, eps) == 0.0
    assert signals.smooth_sign(eps, eps) == pytest.approx(np.tanh(1.0), rel=1e-15)
    for x in (1e-5, 3e-4, 2e-3, 0.7):
        assert signals.smooth_sign(-x, eps) == -signals.smooth_sign(x, eps)
    assert signals.smooth_sign(0.05, eps) == pytest.approx(1.0, abs=1e-15)   # sgn away from the band
    assert signals.smooth_sign(-0.05, eps) == pytest.approx(-1.0, abs=1e-15)


def test_smooth_sign_slope_against_a_finite_difference():
    eps, step = 1e-3, 1e-9
    assert signals.smooth_sign_slope(0.0, eps) == pytest.approx(1.0 / eps, rel=1e-15)
    for x in (-2e-3, -4e-4, 0.0, 1e-4, 1e-3, 3e-3):
        fd = (signals.smooth_sign(x + step, eps) - signals.smooth_sign(x - step, eps)) / (2 * step)
        assert signals.smooth_sign_slope(x, eps) == pytest.approx(fd, rel=1e-6, abs=1e-6)


def test_window_value_holds_on_the_open_interval():
    """Rows [t_start, t_end, value_1, value_2]: the paper's 't > 6 & t < 10', zero at the edges."""
    w = np.array([[6.0, 10.0, 4.0, np.pi / 4], [30.0, 34.0, 4.0, np.pi / 8]])
    assert signals.window_value(w, 8.0) == (4.0, np.pi / 4)
    assert signals.window_value(w, 31.0) == (4.0, np.pi / 8)
    for t in (0.0, 6.0, 10.0, 20.0, 30.0, 34.0, 100.0):
        assert signals.window_value(w, t) == (0.0, 0.0), t
    assert signals.window_value(w, np.nextafter(6.0, 7.0)) == (4.0, np.pi / 4)


def test_window_value_sums_overlaps_and_takes_no_windows():
    w = np.array([[0.0, 2.0, 1.0, -1.0], [1.0, 3.0, 0.5, 2.0]])
    assert signals.window_value(w, 1.5) == (1.5, 1.0)
    assert signals.window_value(np.empty((0, 4)), 1.0) == (0.0, 0.0)


def test_scenario_operator_windows(test_b):
    """SPEC §5: τ_h = [4, π/4] on 6 < t < 10, [4, π/8] on 30 < t < 34, [1, π/6] on 60 < t < 64."""
    w = test_b.windows("operator")
    assert signals.window_value(w, 7.0) == pytest.approx((4.0, np.pi / 4))
    assert signals.window_value(w, 33.0) == pytest.approx((4.0, np.pi / 8))
    assert signals.window_value(w, 61.0) == pytest.approx((1.0, np.pi / 6))
    assert signals.window_value(w, 20.0) == (0.0, 0.0)


@given(st.lists(st.tuples(st.floats(0.001, 1.0), st.floats(0.0, 1.0), st.floats(-5, 5), st.floats(-5, 5)),
                min_size=0, max_size=40),
       st.floats(-1.0, 50.0))
def test_held_value_is_window_value_on_disjoint_sorted_rows(steps, t):
    """The binary search finds what the linear scan finds, on rows that a gap may separate."""
    rows, start = [], 0.0
    for length, gap, v1, v2 in steps:
        rows.append([start, start + length, v1, v2])
        start += length + gap
    rows = np.array(rows, dtype=np.float64).reshape(-1, 4)
    assert signals.held_value(rows, t) == signals.window_value(rows, t)
    for r in rows:   # each row's own start and end: open intervals hold neither
        assert signals.held_value(rows, r[0]) == signals.window_value(rows, r[0])
        assert signals.held_value(rows, r[1]) == signals.window_value(rows, r[1])
