"""The order of a trial's conditions for each participant: a balanced Latin square (Williams 1949).

Conditions are numbered 0..n-1. Row 0 is 0, 1, n-1, 2, n-2, 3, ...; row r adds r to every entry,
modulo n. For an even n these n rows are a Latin square (each condition once in each position) in
which each condition is followed by each other condition exactly once, so that a condition's
carry-over into the next one is balanced too. For an odd n above 1 no square of n rows balances
the carry-over: the n rows and then their reverses, 2n rows (Williams' two-square design), have
each condition twice in each position and each ordered pair of conditions adjacent exactly twice.
One condition has one order.

The participant of index i takes row i mod size(n): the order is a function of n and i alone, and
a full set of participants is size(n) consecutive indices (or a multiple of size(n)).
"""


def size(n: int) -> int:
    """Rows of the design for n conditions: participants in a full, balanced set."""
    if n < 1:
        raise ValueError(f"a design needs at least one condition, got {n}")
    return n if n % 2 == 0 or n == 1 else 2 * n   # one condition: one order, nothing carries over


def first_row(n: int) -> list[int]:
    """0, 1, n-1, 2, n-2, ...: the row every other row is a shift (or, for odd n, a reversed shift) of."""
    row, low, high = [0], 1, n - 1
    while len(row) < n:
        if len(row) % 2:
            row.append(low)
            low += 1
        else:
            row.append(high)
            high -= 1
    return row


def order(n: int, index: int) -> list[int]:
    """The conditions (0..n-1) in the order participant `index` (≥ 0) takes them."""
    if index < 0:
        raise ValueError(f"a participant index is ≥ 0, got {index}")
    r = index % size(n)
    row = [(c + r) % n for c in first_row(n)]
    return row if r < n else row[::-1]
