"""Numba's configuration for the project's kernels (teleop.kernels.jit imports this module, and so
Numba, the first time a kernel is compiled or loaded): the cache of this version of the sources and
the garbage collector while Numba compiles."""

import gc
import os
from pathlib import Path

import numba
import numba.core.event
from numba.core.caching import UserProvidedCacheLocator


class ProjectCacheLocator(UserProvidedCacheLocator):
    """Numba's locator for numba.config.CACHE_DIR, with the subdirectory named after the module's
    path inside the project (e.g. leader_site) rather than a hash of where this checkout is."""

    root: Path   # the directory holding the project's packages (configure)

    def __init__(self, py_func, py_file):
        super().__init__(py_func, py_file)
        rel = Path(py_file).resolve().parent.relative_to(self.root)
        self._cache_path = os.path.join(numba.config.CACHE_DIR, *rel.parts)

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            Path(py_file).resolve().relative_to(cls.root)
        except ValueError:
            return None
        return super().from_function(py_func, py_file)


class CollectWhileCompiling(numba.core.event.Listener):
    """The cyclic garbage collector on while Numba compiles, and as it was after: a program turns
    it off for its start-up (teleop.errors.started), and the compiler makes garbage in cycles (a
    first compilation of Test B's kernels peaked at 461 MB without the collector, 272 MB with
    it). Numba's "numba:compile" event comes only when a kernel is not in the cache, and nests
    (a kernel's callees compile inside it): the outermost one decides."""

    def __init__(self):
        self.depth, self.was_on = 0, True

    def on_start(self, event) -> None:
        if self.depth == 0:
            self.was_on = gc.isenabled()
            gc.enable()
        self.depth += 1

    def on_end(self, event) -> None:
        self.depth -= 1
        if self.depth == 0 and not self.was_on:
            gc.disable()


def configure(cache_dir: Path | None, root: Path):
    """numba, with the listener registered and, unless cache_dir is None (NUMBA_CACHE_DIR set: Numba's
    own locators apply), the kernels of the packages under `root` cached in cache_dir. Called once
    per process (teleop.kernels.jit)."""
    numba.core.event.register("numba:compile", CollectWhileCompiling())
    ProjectCacheLocator.root = root
    if cache_dir is not None:
        numba.config.CACHE_DIR = str(cache_dir)
        # Kernels outside the project (a third-party scheme's) go by Numba's own rule, in the same dir.
        numba.config.CACHE_LOCATOR_CLASSES = (f"{__name__}.ProjectCacheLocator,"
                                              f"{UserProvidedCacheLocator.__module__}.UserProvidedCacheLocator")
    return numba
