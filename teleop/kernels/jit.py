"""The one place that configures Numba: every compiled function is declared with `kernel`.

The on-disk cache is kept per version of the sources, not per checkout:
- Numba's own index checks only the source file of the cached function, so a kernel that inlines
  a plant from another module would keep running the old plant after that module changed. The
  cache directory is therefore keyed by a hash of every source that declares a kernel (editing a
  module without kernels recompiles nothing).
- Numba files each module's cache under a hash of its absolute directory, so a fresh clone of the
  same sources elsewhere would compile everything again. `ProjectCacheLocator` files it under the
  module's path inside the project instead, so every checkout and installation of the same
  sources on this machine shares one compiled copy.
NUMBA_CACHE_DIR, when set, wins (and Numba's own locators apply).

`specialize` makes a kernel of one template per set of bound functions (a site's tick, a
scheme's control laws): compiled code, cached on disk like any kernel, with no per-call dispatch.
"""

import gc
import hashlib
import inspect
import os
import sys
import types
from pathlib import Path

import numba
import numba.core.event
from numba.core.caching import UserProvidedCacheLocator

PACKAGES = ("teleop", "leader_site", "follower_site", "netem")
ROOT = Path(__file__).resolve().parents[2]     # the directory holding the packages
_configured = False


def cache_dir() -> Path:
    """~/.cache/teleop/numba-<hash of every kernel source> (XDG_CACHE_HOME honoured)."""
    digest = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            source = path.read_bytes()
            if b"@kernel" in source:
                digest.update(path.relative_to(ROOT).as_posix().encode())
                digest.update(source)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "teleop"
    return base / f"numba-{digest.hexdigest()[:16]}"


class ProjectCacheLocator(UserProvidedCacheLocator):
    """Numba's locator for numba.config.CACHE_DIR, with the subdirectory named after the module's
    path inside the project (e.g. leader_site) rather than a hash of where this checkout is."""

    def __init__(self, py_func, py_file):
        super().__init__(py_func, py_file)
        rel = Path(py_file).resolve().parent.relative_to(ROOT)
        self._cache_path = os.path.join(numba.config.CACHE_DIR, *rel.parts)

    @classmethod
    def from_function(cls, py_func, py_file):
        try:
            Path(py_file).resolve().relative_to(ROOT)
        except ValueError:
            return None
        return super().from_function(py_func, py_file)


def cache_location() -> Path:
    """Where this process's kernels are cached: NUMBA_CACHE_DIR when set, else `cache_dir()`."""
    return Path(os.environ["NUMBA_CACHE_DIR"]) if "NUMBA_CACHE_DIR" in os.environ else cache_dir()


def compiled_before() -> bool:
    """Whether this version of the kernels has been compiled on this machine (an index exists)."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return True   # someone else's cache: nothing to say about it
    return any(cache_dir().rglob("*.nbi"))


def announce_compilation(who: str) -> None:
    """One line on stderr when this run will compile the kernels (a new version of the sources)."""
    if not compiled_before():
        print(f"{who}: compiling the kernels for this version of the sources, once (10 to 40 s on two cores; "
              f"`teleop compile` does it ahead, as make does at set-up)...",
              file=sys.stderr, flush=True)


class _CollectWhileCompiling(numba.core.event.Listener):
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


def _configure() -> None:
    global _configured
    if not _configured:
        numba.core.event.register("numba:compile", _CollectWhileCompiling())
        if "NUMBA_CACHE_DIR" not in os.environ:
            numba.config.CACHE_DIR = str(cache_dir())
            # Kernels outside the project (a third-party scheme's) go by Numba's own rule, in the same dir.
            numba.config.CACHE_LOCATOR_CLASSES = f"{__name__}.ProjectCacheLocator,{UserProvidedCacheLocator.__module__}.UserProvidedCacheLocator"
        _configured = True


# Options of a kernel compiled without Numba's runtime (NRT): it pays no reference count per array
# it touches (they were most of a tick's time: docs/performance.md) and cannot allocate (Numba
# refuses to compile an allocation in it), so its caller allocates what it works in. The per-tick
# and per-message kernels are compiled so: `@kernel(**NO_RUNTIME)`, `specialize(..., NO_RUNTIME)`.
NO_RUNTIME = {"_nrt": False}

# Options of every kernel. error_model="numpy": a float division is IEEE's (x/0 is ±inf or NaN)
# instead of a test that raises ZeroDivisionError. That test was a branch in every division, and
# a loop with a branch that may raise is never vectorised (the FLNN's hidden layer, whose tanh is
# arithmetic). No run divided by zero (it would have stopped): the same bits.
KERNEL_OPTIONS = {"cache": True, "error_model": "numpy"}


def kernel(fn=None, **options):
    """numba.njit(**KERNEL_OPTIONS, **options), with the cache configured first. `@kernel` or
    `@kernel(inline="always")`."""
    _configure()
    if fn is None:
        return numba.njit(**KERNEL_OPTIONS, **options)
    return numba.njit(**KERNEL_OPTIONS)(fn)


def specialize(template, tag: str, options: dict | None = None, **bindings):
    """A kernel of the plain function `template` in which the global names of `bindings` mean the
    given objects (kernels, constants): numba.njit(**KERNEL_OPTIONS, **options) of a copy of it.

    Numba freezes globals when compiling, so each binding set is its own compiled function; its
    name `<template>__<tag>_<digest>` keeps the cache entries apart (the cache is keyed by name
    and source file) and the digest, of the source files of the bound kernels, recompiles it when
    one outside this project's packages (a third-party scheme) changes.
    """
    _configure()
    digest = hashlib.sha256()
    for name in sorted(bindings):
        py_func = getattr(bindings[name], "py_func", None)
        digest.update(name.encode())
        if py_func is not None:
            digest.update(Path(inspect.getfile(py_func)).read_bytes())
    namespace = dict(template.__globals__)
    namespace.update(bindings)
    fn = types.FunctionType(template.__code__, namespace, template.__name__, template.__defaults__,
                            template.__closure__)
    fn.__qualname__ = f"{template.__qualname__}__{tag}_{digest.hexdigest()[:12]}"
    fn.__module__, fn.__doc__ = template.__module__, template.__doc__
    return numba.njit(**KERNEL_OPTIONS, **(options or {}))(fn)
