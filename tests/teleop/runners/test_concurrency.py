"""Calls side by side in threads: results in order, every call waited for, the first error raised."""

import pytest

from teleop.runners.concurrency import concurrently


def test_side_by_side_calls_raise_the_first_error_with_a_note_of_the_other():
    def fails(text):
        def call():
            raise RuntimeError(text)
        return call

    with pytest.raises(RuntimeError, match="here") as info:
        concurrently([fails("here"), fails("in the helper")], 2)
    assert info.value.__notes__ == ["and, beside it: RuntimeError: in the helper"]
    assert concurrently([lambda: 1, lambda: 2], 2) == [1, 2] == concurrently([lambda: 1, lambda: 2], 1)
