"""The leader site: the 2-DOF manipulator, its controller and its process."""

import teleop  # noqa: F401  (first: it keys the kernel cache to the sources)
