"""The `teleop` program's entry point ([project.scripts] in pyproject.toml): the cyclic garbage
collector off before anything is imported, then the command (teleop.apps.cli.program).

Why off, and when it comes back: teleop.errors.started."""

import gc
from typing import NoReturn


def teleop() -> NoReturn:
    gc.disable()
    from teleop.apps.cli import program

    program()
