"""How a program's start ends (teleop.errors.started), and how it reports a bug apart from its
user's mistakes (teleop.errors.report_bug, USER_ERRORS)."""

import gc
import tempfile

from teleop.errors import TRACEBACK_FILE, USER_ERRORS, RunFailure, UserError, outcome_of, report_bug, started
from teleop.net import transport
from teleop.site import config as site_config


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


def _raised(exc: BaseException) -> BaseException:
    try:
        raise exc
    except BaseException as caught:
        return caught


def test_a_bug_is_one_line_naming_the_file_that_holds_its_traceback(tmp_path, capsys, monkeypatch):
    """In the run directory when there is one; in a new temporary file otherwise."""
    exc = _raised(FloatingPointError("non-finite state at t = 3.2 s\nsecond line"))
    assert report_bug("follower", exc, tmp_path) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (f"follower: internal error: FloatingPointError: non-finite state at t = 3.2 s (a bug, not your "
                    f"input; the traceback is in {tmp_path / TRACEBACK_FILE})")
    text = (tmp_path / TRACEBACK_FILE).read_text()
    assert text.startswith("Traceback") and "_raised" in text and "second line" in text
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    assert report_bug("teleop simulate", exc, tmp_path / "missing") == 1
    (kept,) = (tmp_path / "tmp").iterdir()
    assert kept.name.startswith("teleop-simulate-") and kept.read_text() == text
    assert str(kept) in capsys.readouterr().err


def test_the_input_errors_are_user_errors_and_a_plain_value_error_is_not():
    from netem.profiles import ProfileError
    from teleop.config.scenario import ScenarioError
    from teleop.net.wire import WireError
    from teleop.results.outputs import OutputError

    assert all(issubclass(e, USER_ERRORS) for e in (ScenarioError, ProfileError, OutputError))
    assert not isinstance(ValueError("nan metric"), USER_ERRORS)
    assert not issubclass(WireError, USER_ERRORS)   # a malformed message is the sender's, counted, not the user's
    assert issubclass(transport.TransportError, RunFailure) and issubclass(site_config.SiteFailure, RunFailure)


def test_each_way_out_of_a_process_has_its_own_outcome():
    """What a site or the proxy writes to meta.json as its outcome, from what ended it."""
    assert outcome_of(SystemExit(0)) == outcome_of(KeyboardInterrupt()) == "terminated"
    assert outcome_of(RunFailure("peer never came")) == "failed: peer never came"
    assert outcome_of(UserError("bad --scenario")) == "failed: bad --scenario"
    assert outcome_of(ZeroDivisionError("division by zero\nmore")) == "failed: internal error: ZeroDivisionError: division by zero"
