"""How every program ends: the errors it reports as a user mistake (exit status 2 and one line,
no traceback), and its exit (`leave`)."""

import gc
import sys
from typing import NoReturn

from netem.profiles import ProfileError
from teleop.config.scenario import ScenarioError
from teleop.results.outputs import OutputError

USER_ERRORS = (ScenarioError, ProfileError, OutputError, ValueError)


def leave(status: int) -> NoReturn:
    """End the program with `status`, its work done. What it made is frozen out of the garbage
    collector first (gc.freeze): the interpreter's teardown otherwise traverses Numba's type
    registries and the kernels' objects in pass after pass (0.29 s after a `teleop simulate`
    here, 0.03 s frozen: `docs/performance.md`). The rest of the exit is the usual one: atexit
    handlers run, non-daemon threads are waited for, objects are freed as their counts fall."""
    gc.freeze()
    sys.exit(status)
