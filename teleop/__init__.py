"""Shared core of the teleoperation co-simulation.

Importing it first (every site package does) points Numba's on-disk kernel cache at a directory
keyed by a hash of the project's kernel sources (every module that defines a Numba function).
Numba checks only the source file of the cached function itself, so a kernel that inlines a
plant from another module would otherwise keep running the old plant after that module changed.
Modules without kernels cannot change compiled code, so editing them recompiles nothing.
"""

import hashlib
import os
from pathlib import Path


def _kernel_cache_dir() -> Path:
    root = Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    for pkg in ("teleop", "leader_site", "follower_site", "netem"):
        for path in sorted((root / pkg).glob("*.py")):
            source = path.read_bytes()
            if b"@njit" in source:
                digest.update(path.name.encode())
                digest.update(source)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "teleop"
    return base / f"numba-{digest.hexdigest()[:16]}"


if "NUMBA_CACHE_DIR" not in os.environ:
    import numba

    numba.config.CACHE_DIR = str(_kernel_cache_dir())
