"""Calls run side by side in threads of one process, all waited for, the first error raised (the
in-process runner's halves of a run; a study's work beside its cluster's start)."""

from __future__ import annotations

import threading
from collections.abc import Callable


def concurrently(calls: list[Callable[[], object]], threads: int, name: str = "teleop-simulate-helper") -> list:
    """The results of calls (functions of no arguments), in order; with threads >= 2 the last runs
    in a thread of its own (`name`) beside the others (numpy and the kernels compiled without the
    GIL run side by side). Once all are done, the first exception is raised, with a note of any
    other."""
    if threads < 2 or len(calls) < 2:
        return [call() for call in calls]
    out: list = [None]
    failed: list[BaseException] = []

    def last() -> None:
        try:
            out[0] = calls[-1]()
        except BaseException as exc:
            failed.append(exc)

    helper = threading.Thread(target=last, name=name, daemon=True)
    helper.start()
    first: list = []
    try:
        first = [call() for call in calls[:-1]]
    except BaseException as exc:
        failed.insert(0, exc)
    helper.join()   # after a Ctrl-C here too: the helper's call ends on its own
    if failed:
        for other in failed[1:]:
            failed[0].add_note(f"and, beside it: {type(other).__name__}: {other}")
        raise failed[0]
    return [*first, out[0]]
