"""Where the kernels of this version of the sources are cached: ~/.cache/teleop/numba-<hash of
every kernel source>, the directory Numba's cache (teleop.kernels.numbacfg) and the module of the
kernels compiled ahead of time (teleop.kernels.aot) share. Neither Numba nor the kernels are
imported here."""

import functools
import hashlib
import os
from pathlib import Path

PACKAGES = ("teleop", "leader_site", "follower_site", "netem")
ROOT = Path(__file__).resolve().parents[2]     # the directory holding the packages


# What marks a source compiled into the kernels: a kernel, an intrinsic, or constants they freeze
# (a module of those says so in a comment holding the last marker).
MARKERS = (b"@kernel", b"@Intrinsic", b"compiled into the kernels: teleop.kernels.cache")


@functools.cache
def sources_digest() -> str:
    """A hash of every source compiled into the kernels (MARKERS; path and text), read once per
    process."""
    digest = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            source = path.read_bytes()
            if any(marker in source for marker in MARKERS):
                digest.update(path.relative_to(ROOT).as_posix().encode())
                digest.update(source)
    return digest.hexdigest()[:16]


def cache_dir() -> Path:
    """~/.cache/teleop/numba-<hash of every kernel source> (XDG_CACHE_HOME honoured)."""
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "teleop"
    return base / f"numba-{sources_digest()}"


def cache_location() -> Path:
    """Where this process's kernels are cached: NUMBA_CACHE_DIR when set, else `cache_dir()`."""
    return Path(os.environ["NUMBA_CACHE_DIR"]) if "NUMBA_CACHE_DIR" in os.environ else cache_dir()
