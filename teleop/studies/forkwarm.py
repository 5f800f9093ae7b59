"""Imported by a local cluster's forkserver before it forks any worker (teleop.studies.tasks):
sets the workers' heap (tasks.hold_heap, which each forked worker inherits) and runs the pickled
RunSpec named by $TELEOP_STUDY_WARM for a few milliseconds, so that every kernel is loaded once in
the forkserver and inherited by each forked worker. Best effort: a warm-up that fails leaves the
workers to load the kernels themselves (their first task's warm-up). What the forkserver has made
is then frozen out of the garbage collector (gc.freeze, as Python's documentation advises before a
fork): a worker's collections never traverse the objects it inherits (teleop.errors.started says
what they cost), nor write to their pages."""

import gc
import os
import pickle

from teleop.studies import tasks


def _warm() -> None:
    tasks.hold_heap()
    path = os.environ.get(tasks.WARM_ENV)
    if not path:
        return
    try:
        with open(path, "rb") as fh:
            rs = pickle.load(fh)
        tasks.warm_up(rs)
    except Exception:  # noqa: BLE001  the workers warm up themselves instead
        pass
    gc.freeze()


_warm()
