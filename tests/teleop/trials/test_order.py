"""The order of a trial's conditions is a balanced Latin square (Williams): over any full set of
participants every condition stands in every position equally often and follows every other
condition equally often, for odd counts through the doubled square; the order is a function of
the participant's index alone."""

from collections import Counter

import pytest
from hypothesis import given
from hypothesis import strategies as st

from teleop.trials import order

COUNTS = st.integers(min_value=1, max_value=16)
INDICES = st.integers(min_value=0, max_value=10_000)


def _design(n: int, first: int) -> list[list[int]]:
    """The orders of size(n) consecutive participants from index `first`: a full set."""
    return [order.order(n, first + k) for k in range(order.size(n))]


@given(COUNTS, INDICES)
def test_every_order_takes_every_condition_once(n, index):
    assert sorted(order.order(n, index)) == list(range(n))


@given(COUNTS, INDICES)
def test_over_a_full_set_each_condition_is_in_each_position_equally_often(n, first):
    rows = _design(n, first)
    per = order.size(n) // n   # 1 for even n (and n = 1), 2 for odd n
    for position in range(n):
        assert Counter(row[position] for row in rows) == {c: per for c in range(n)}, position


@given(COUNTS, INDICES)
def test_over_a_full_set_each_condition_follows_each_other_equally_often(n, first):
    rows = _design(n, first)
    pairs = Counter((a, b) for row in rows for a, b in zip(row, row[1:]))
    per = order.size(n) // n
    assert pairs == {(a, b): per for a in range(n) for b in range(n) if a != b}


@pytest.mark.parametrize("n", [3, 5, 7])
def test_for_an_odd_count_one_square_is_not_enough(n):
    """Why the odd design is doubled: its first n rows alone leave some ordered pair out."""
    pairs = Counter((a, b) for row in _design(n, 0)[:n] for a, b in zip(row, row[1:]))
    assert len(pairs) < n * (n - 1)


@given(COUNTS, INDICES)
def test_the_order_is_reproducible_from_the_index(n, index):
    assert order.order(n, index) == order.order(n, index) == order.order(n, index + order.size(n))


def test_the_designs_are_williams_squares():
    assert _design(4, 0) == [[0, 1, 3, 2], [1, 2, 0, 3], [2, 3, 1, 0], [3, 0, 2, 1]]
    assert _design(3, 0) == [[0, 1, 2], [1, 2, 0], [2, 0, 1], [2, 1, 0], [0, 2, 1], [1, 0, 2]]
    assert _design(1, 0) == [[0]] and _design(2, 0) == [[0, 1], [1, 0]]


def test_a_design_needs_a_condition_and_an_index_is_not_negative():
    with pytest.raises(ValueError):
        order.size(0)
    with pytest.raises(ValueError):
        order.order(3, -1)
