"""How a program's start ends (teleop.errors.started)."""

import gc

from teleop.errors import started


def test_started_freezes_what_start_up_made_and_turns_the_collector_back_on():
    gc.disable()
    try:
        before = gc.get_freeze_count()
        started()
        assert gc.isenabled() and gc.get_freeze_count() > before
    finally:
        gc.unfreeze()
        gc.enable()


def test_started_does_nothing_where_the_collector_was_never_turned_off():
    """A command called in-process (the tests) leaves the caller's collector as it was."""
    assert gc.isenabled()
    before = gc.get_freeze_count()
    started()
    assert gc.isenabled() and gc.get_freeze_count() == before
