"""Imported by a local cluster's forkserver before it forks any worker (teleop.studies.tasks), as
its one preload: it sets the workers' heap first of all (teleop.studies.heap: before any other
import, so that no thread has allocated yet), imports what every worker needs, and runs the
pickled RunSpec named by $TELEOP_STUDY_WARM for a few milliseconds, so that every kernel is loaded
once in the forkserver and inherited by each forked worker. Best effort: a warm-up that fails
leaves the workers to load the kernels themselves (their first task's warm-up). What the
forkserver has made is then frozen out of the garbage collector (gc.freeze, as Python's
documentation advises before a fork): a worker's collections never traverse the objects it
inherits (teleop.errors.started says what they cost), nor write to their pages."""

from teleop.studies import heap

heap.hold()

import gc  # noqa: E402
import os  # noqa: E402
import pickle  # noqa: E402

import distributed  # noqa: E402,F401  what every worker imports
import numpy  # noqa: E402,F401

from teleop.studies import tasks  # noqa: E402


def _warm() -> None:
    path = os.environ.get(tasks.WARM_ENV)
    if path:
        try:
            with open(path, "rb") as fh:
                rs = pickle.load(fh)
            tasks.warm_up(rs)
        except Exception:  # noqa: BLE001  the workers warm up themselves instead
            pass
    gc.freeze()


_warm()
