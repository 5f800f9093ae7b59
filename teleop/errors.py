"""How every program ends: its user's mistakes (UserError: exit status 2 and one line, no
traceback), a run that could not go on (RunFailure: exit status 1 and its reason in one line),
anything else (a bug: exit status 1, one line naming the file that holds its traceback:
`report_bug`), and its exit (`leave`).

A check of the input raises a UserError (or one of its subclasses: ScenarioError, ProfileError,
OutputError, ...) naming what is wrong and where. A ValueError or RuntimeError of any other kind
is not the user's: a non-finite state mid-run, a NaN metric or a broken invariant is a bug, and is
reported as one. This module imports nothing of the project, so that every module can import it."""

import gc
import os
import sys
import tempfile
import traceback
from pathlib import Path
from typing import NoReturn

TRACEBACK_FILE = "traceback.txt"


class UserError(ValueError):
    """Input that cannot be run (a bad file, option, value or environment the user chose): the
    message names what and where, in one line."""


class RunFailure(RuntimeError):
    """A run that cannot go on for a reason outside the program (a process or the link gone, a
    queue overflowed, a child failed): the message says which, in one line."""


USER_ERRORS = (UserError,)


def report_bug(program: str, exc: BaseException, run_dir: Path | None = None) -> int:
    """A bug (an exception neither a UserError nor a RunFailure): its full traceback written to
    run_dir/traceback.txt, or to a new temporary file where run_dir is None, not a directory or
    not writable; one line on stderr naming the error and that file. Returns the exit status, 1."""
    text = "".join(traceback.format_exception(exc))
    path = None
    if run_dir is not None and Path(run_dir).is_dir():
        try:
            (Path(run_dir) / TRACEBACK_FILE).write_text(text)
            path = Path(run_dir) / TRACEBACK_FILE
        except OSError:   # a directory it cannot write to: the temporary file instead
            pass
    if path is None:
        fd, name = tempfile.mkstemp(prefix=f"{program.replace(' ', '-')}-", suffix=f".{TRACEBACK_FILE}")
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        path = Path(name)
    print(f"{program}: internal error: {describe(exc)} (a bug, not your input; the traceback is in {path})",
          file=sys.stderr, flush=True)
    return 1


def describe(exc: BaseException) -> str:
    """An exception in one line: its type and the first line of its message."""
    first = str(exc).strip().splitlines()
    return type(exc).__name__ + (f": {first[0]}" if first else "")


def outcome_of(exc: BaseException) -> str:
    """How a process that exc ended says it ended (meta.json's outcome): "terminated" by SIGTERM
    (teleop.net.process.install_sigterm_handler) or Ctrl-C; "failed: REASON" for a run that could
    not go on or a user's mistake; "failed: internal error: ..." for anything else (a bug)."""
    if isinstance(exc, (SystemExit, KeyboardInterrupt)):
        return "terminated"
    if isinstance(exc, (RunFailure, *USER_ERRORS)):
        return f"failed: {exc}"
    return f"failed: internal error: {describe(exc)}"


def started() -> None:
    """A program's start-up is over: what it made is frozen out of the cyclic garbage collector
    (gc.freeze), and the collector, which the program turned off before its imports
    (teleop/apps/start.py, `python -m teleop.apps.cli`, the packages' `__main__`), is back on.
    Start-up makes ~10^5 objects that live as long as the program (the modules, Numba's type
    registries, the loaded kernels), and the collector traversed them pass after pass while they
    were made: a `teleop simulate` of Test B s2 took 0.2 s longer (docs/performance.md). A
    program that runs on (a site, the proxy, a launch, a study) calls this once it has started,
    and so does one about to make figures or a recording (objects in cycles, as many as the run
    is long); a short command (simulate, check, ...) leaves with the collector off. Numba has it
    on while it compiles (teleop.kernels.jit). Nothing is done where the collector was never
    turned off (a command called in-process, as the tests do)."""
    if not gc.isenabled():
        gc.freeze()
        gc.enable()


def leave(status: int) -> NoReturn:
    """End the program with `status`, its work done. What it made is frozen out of the garbage
    collector first (gc.freeze): the interpreter's teardown otherwise traverses Numba's type
    registries and the kernels' objects in pass after pass (0.29 s after a `teleop simulate`
    here, 0.03 s frozen: `docs/performance.md`). The rest of the exit is the usual one: atexit
    handlers run, non-daemon threads are waited for, objects are freed as their counts fall."""
    gc.freeze()
    sys.exit(status)
