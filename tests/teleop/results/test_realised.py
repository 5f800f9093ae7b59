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


def _taken(x: np.ndarray, chunk: int) -> realised.Sample:
    sample = realised.Sample(x.size)
    for first in range(0, x.size, chunk):
        part = x[first:first + chunk]
        sample.take(first + np.arange(part.size), x=part)
    return sample


def test_a_record_within_the_cap_gives_the_whole_record_s_statistics_to_the_bit():
    x = np.random.default_rng(3).gamma(2.0, 0.01, 50_001)
    sample = _taken(x, 4096)
    assert sample.every == 1 and np.array_equal(sample.values("x"), x)
    assert sample.exact(realised.quantiles_ms(sample.values("x")), "x", 1e3) == realised.quantiles_ms(x)


def test_a_longer_record_keeps_every_kth_row_with_its_count_and_max_exact(monkeypatch):
    """An hour's messages in bounded memory: the sample is every k-th row of the record (the
    same rows whatever the chunks), the count and the max the record's own."""
    monkeypatch.setattr(realised, "SAMPLE_CAP", 10_000)
    x = np.random.default_rng(4).gamma(2.0, 0.01, 95_000)
    x[12_345] = 9.0   # a spike off the sample's rows
    sample = _taken(x, 7_777)
    assert sample.every == 10 and np.array_equal(sample.values("x"), x[::10])
    got = sample.exact(realised.quantiles_ms(sample.values("x")), "x", 1e3)
    whole = realised.quantiles_ms(x)
    assert got["n"] == x.size and got["max"] == whole["max"] == 9000.0 and got["sampled_every"] == 10
    assert abs(got["p50"] - whole["p50"]) < 0.02 * whole["p50"] and abs(got["p99"] - whole["p99"]) < 0.05 * whole["p99"]
