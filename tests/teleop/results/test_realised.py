"""The link reports' statistics (teleop.results.realised)."""

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from teleop.results import realised


def _ks_by_search(a: np.ndarray, b: np.ndarray) -> float:
    """sup |F_a − F_b| at every point of either sample, each distribution by binary search."""
    at = np.concatenate([a, b])
    return float(np.max(np.abs(np.searchsorted(a, at, "right") / a.size - np.searchsorted(b, at, "right") / b.size)))


SAMPLES = st.lists(st.integers(0, 40), min_size=1, max_size=300).map(lambda v: np.sort(np.array(v) * 1e-3))


@given(SAMPLES, SAMPLES)
def test_the_ks_distance_is_the_supremum_at_the_sample_points_to_the_bit(a, b):
    """Ties within and across the samples included (delays are whole ticks in virtual time)."""
    assert realised.ks_distance(a, b) == _ks_by_search(a, b)
    assert realised.ks_distance(a, a) == 0.0


def test_the_ks_distance_of_disjoint_samples_is_one_and_of_an_empty_one_none():
    assert realised.ks_distance(np.array([1.0, 2.0]), np.array([3.0])) == 1.0
    assert realised.ks_distance(np.array([]), np.array([3.0])) is None


def test_the_ks_distance_stops_at_nan_rather_than_loop():
    """A NaN sorts last; the merge ends there (with its counts over the whole samples)."""
    assert realised.ks_distance(np.array([1.0, np.nan]), np.array([1.0, 2.0])) == 0.5
    assert realised.ks_distance(np.array([np.nan]), np.array([np.nan])) == 0.0
