"""Process lifecycle of the networked programs (the sites and the proxy): how SIGTERM ends them,
where fd 1 points, and the Python thread state of the foreign threads that call into Python.

- `install_sigterm_handler()`: SIGTERM raises SystemExit(143) in the main thread, so that the
  `with` blocks unwind and close their sessions and files (a Zenoh session left open hangs the
  interpreter at exit: teleop.net.transport); `SIGTERM_HELD` defers it past a block that must
  finish whole.
- `stdout_to_stderr()`: fd 1 made a copy of fd 2, for a library that writes its log to fd 1.
- `pin_thread_state()`: a thread that Python did not start keeps the thread state its first
  call into Python created.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys
import threading
from types import FrameType


def install_sigterm_handler() -> None:
    """Make SIGTERM raise SystemExit(143) in the main thread, so `with` blocks close sessions;
    inside a `SIGTERM_HELD` block, at the block's end.

    Must be called from the main thread.
    """

    def on_sigterm(signum: int, frame: FrameType | None) -> None:
        if SIGTERM_HELD.depth:
            SIGTERM_HELD.pending = signum
            return
        sys.exit(128 + signum)

    signal.signal(signal.SIGTERM, on_sigterm)


class _Held:
    """`with SIGTERM_HELD:` a block that a SIGTERM does not cut: its SystemExit comes at the end of
    the outermost held block. Otherwise it may come between any two statements, e.g. after a
    site's rows went to its file and before they went to its recording; a site holds it while it
    hands rows on (teleop.site.outputs.Recorder). Main thread only, as the handler runs there."""

    def __init__(self) -> None:
        self.depth, self.pending = 0, None

    def __enter__(self) -> None:
        self.depth += 1

    def __exit__(self, *exc: object) -> None:
        self.depth -= 1
        if self.depth == 0 and self.pending is not None:
            signum, self.pending = self.pending, None
            sys.exit(128 + signum)


SIGTERM_HELD = _Held()


def stdout_to_stderr() -> None:
    """Point file descriptor 1 at what fd 2 is; what Python had buffered for stdout goes to the
    old fd 1 first. For a library that writes its log to fd 1 (Zenoh's binding: transport.log_to_stderr);
    call it only in a process that prints nothing of its own on stdout (the proxy, the sites)."""
    sys.stdout.flush()
    os.dup2(sys.stderr.fileno(), 1)


_pinned = threading.local()   # set on a thread whose thread state is pinned: lives as long as that state


def pin_thread_state() -> None:
    """Keep the Python thread state of the calling thread, one Python did not start (a Zenoh
    thread, in a callback), for the thread's life.

    Such a thread enters each call into Python with PyGILState_Ensure, which, on a thread that
    holds no state, creates one (a 16 KB frame stack mapped for it) and destroys it again on
    leaving: two system calls, a page fault and the other core's TLB flushed, per call (CPython
    gh-146219). One Ensure left outstanding keeps the state, as that issue's documentation
    advises. Contract: the thread makes no call into Python after the interpreter finalizes (a
    Zenoh session is closed before, transport's Shutdown), and lives as long as the process (the
    state of one that ended would stay allocated). The thread's thread-local Python state lasts
    from one call to the next.
    """
    if not getattr(_pinned, "held", False):
        ctypes.pythonapi.PyGILState_Ensure()
        _pinned.held = True
