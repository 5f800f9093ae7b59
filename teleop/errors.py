"""How every program ends: the errors it reports as a user mistake (exit status 2 and one line,
no traceback), and its exit (`leave`)."""

import gc
import sys
from typing import NoReturn

from netem.profiles import ProfileError
from teleop.config.scenario import ScenarioError
from teleop.results.outputs import OutputError

USER_ERRORS = (ScenarioError, ProfileError, OutputError, ValueError)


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
