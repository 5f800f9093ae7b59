"""The follower site: the skid-steering robot, its observer and controller, and its process."""

import teleop  # noqa: F401  (first: it keys the kernel cache to the sources)
