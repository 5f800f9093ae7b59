"""The one place that configures Numba: every compiled function is declared with `kernel`.

A kernel is a `Kernel`: the function as written (`py_func`), compiled by Numba the first time a
program calls it or compiles a kernel that calls it. Numba is imported then, not before (its
import and its first load from the cache are ~0.5 s of a command's start-up), so a program that
runs only what was compiled ahead of time (teleop.kernels.aot: the kernels a run calls from Python,
compiled by `teleop compile` into an extension module of this version of the sources) never
imports it.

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

import functools
import hashlib
import inspect
import os
import sys
import threading
import types
import weakref
from pathlib import Path

from teleop.kernels import aot

# jit's names too (the bench, teleop compile and the tests read them here)
from teleop.kernels.cache import (  # noqa: F401
    PACKAGES,
    ROOT,
    cache_dir,
    cache_location,
    sources_digest,
)

_numba_module = None   # numba, once a kernel is compiled or loaded by it (_numba)
# Held while Numba is configured or a kernel's dispatcher or intrinsic is made: a run's threads may
# call kernels for the first time at once (reentrant: making a dispatcher configures Numba).
_setting_up = threading.RLock()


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


def _numba():
    """numba, imported and configured the first time a kernel needs it: the compile listener
    (teleop.kernels.numbacfg.CollectWhileCompiling) and the cache of this version of the sources
    (teleop.kernels.numbacfg.ProjectCacheLocator), before any kernel is compiled or loaded."""
    global _numba_module
    with _setting_up:
        if _numba_module is None:
            from teleop.kernels import numbacfg

            _numba_module = numbacfg.configure(None if "NUMBA_CACHE_DIR" in os.environ else cache_dir(), ROOT)
    return _numba_module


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

# While set (record_calls), the calls from Python of every kernel: (kernel, args).
_recorded: list | None = None
_made: "weakref.WeakSet[Kernel]" = weakref.WeakSet()   # every Kernel (record_calls resets their calls)


def record_calls(on: bool) -> list:
    """Start (on) or stop recording the calls from Python of every kernel (teleop/apps/ahead.py);
    stopping returns them, [(kernel, args)]. Either way each kernel decides afresh at its next
    call how to run it."""
    global _recorded
    calls, _recorded = _recorded or [], ([] if on else None)
    for k in list(_made):
        k._call = k._first_call
    return calls


class Kernel:
    """A compiled function of the project. `py_func` is the function as written; `dispatcher`,
    Numba's `njit(**KERNEL_OPTIONS, **options)` of it, is made the first time it is needed: a call
    from Python, or the compilation of a kernel that calls it (Numba types a Kernel as its
    dispatcher, `_numba_type_`, and inlines it by its `targetoptions`). A call from Python runs the
    export of this version's ahead-of-time module (teleop.kernels.aot) when it has one for the
    types of the arguments, else the dispatcher. Any other attribute is the dispatcher's (`stats`,
    `signatures`, `inspect_asm`)."""

    def __init__(self, py_func, options: dict, made_by: tuple | None = None):
        functools.update_wrapper(self, py_func, updated=())   # its name, module, docstring, __wrapped__
        self.py_func, self.options = py_func, dict(options)
        self.key = f"{py_func.__module__}.{py_func.__qualname__}"
        self._dispatcher = None
        self._made_by = made_by   # (template, tag, options, bindings) of a specialized kernel: its pickle
        self._call = self._first_call
        _made.add(self)

    def __repr__(self) -> str:
        return f"<kernel {self.key}>"

    @property
    def dispatcher(self):
        if self._dispatcher is None:
            with _setting_up:
                if self._dispatcher is None:
                    self._dispatcher = _numba().njit(**{**KERNEL_OPTIONS, **self.options})(self.py_func)
        return self._dispatcher

    @property
    def _numba_type_(self):
        return self.dispatcher._numba_type_

    @property
    def targetoptions(self) -> dict:
        return self.dispatcher.targetoptions

    def __getattr__(self, name: str):
        # Only a public name is the dispatcher's: a probe of another (pickle's, a library's) is not
        # a reason to import Numba.
        if name.startswith("_") or name in ("py_func", "options", "key"):
            raise AttributeError(name)
        return getattr(self.dispatcher, name)

    def __call__(self, *args, **kws):
        return self._call(*args, **kws) if kws else self._call(*args)

    def _first_call(self, *args, **kws):
        if _recorded is not None:
            self._call = self._recording_call
        else:
            exports = aot.exports(self.key)
            self._call = functools.partial(_ahead_or_jit, self, exports) if exports else self.dispatcher
        return self._call(*args, **kws)

    def _recording_call(self, *args, **kws):
        if not kws:
            _recorded.append((self, args))
        return self.dispatcher(*args, **kws)

    def __reduce__(self):
        if self._made_by is not None:
            return _respecialize, self._made_by
        try:
            named = _module_kernel(self.py_func.__module__, self.py_func.__qualname__)
        except (ImportError, AttributeError):
            named = None
        if named is self:
            return _module_kernel, (self.py_func.__module__, self.py_func.__qualname__)
        import cloudpickle  # Dask's; only a kernel not reachable by its name needs it

        return _kernel_by_value, (cloudpickle.dumps(self.py_func), self.options)


def _kernel_by_value(py_func: bytes, options: dict) -> "Kernel":
    """A kernel pickled with its function (cloudpickle's bytes of it); not cached on disk: a
    function rebuilt from its bytes has no source file to key the cache by."""
    import pickle

    return Kernel(pickle.loads(py_func), {**options, "cache": False})


def _ahead_or_jit(k: Kernel, exports: dict, *args, **kws):
    fn = None if kws else exports.get(aot.argument_types(args))
    return fn(*args) if fn is not None else k.dispatcher(*args, **kws)


def direct(k: Kernel, args: tuple):
    """Kernel `k` compiled (or loaded from the cache) for the types of `args`, as a function that
    runs it without Numba's dispatch. The dispatcher types every argument of every call, ~0.15 µs
    apiece: 4 of the 5 µs a site's exchange (27 arguments) took from Python, its own work being
    ~0.6 µs. The entry point types none and checks none, so this is for a call repeated with
    arguments of these same types only (the same arrays, numbers of the same kind), which the
    caller guarantees (teleop/site/sites.py); a float or a bool is converted as the dispatcher
    would, an array of another dtype or layout would be misread."""
    d = k.dispatcher
    return d.compile(tuple(d.typeof_pyval(a) for a in args))


def _module_kernel(module: str, qualname: str) -> Kernel:
    obj = sys.modules[module] if module in sys.modules else __import__(module, fromlist=["_"])
    for part in qualname.split("."):
        obj = getattr(obj, part)
    return obj


def kernel(fn=None, **options):
    """A Kernel of `fn`, compiled with KERNEL_OPTIONS and `options`: `@kernel` or
    `@kernel(inline="always")`."""
    if fn is None:
        return lambda f: Kernel(f, options)
    return Kernel(fn, options)


class Intrinsic:
    """A function written in LLVM IR for kernels to call (numba.extending.intrinsic), made the
    first time a kernel that calls it is compiled: `define` imports what it needs of Numba and
    returns the intrinsic, which Numba types by `_numba_type_`. `python` does the same in Python,
    where a kernel runs as Python (NUMBA_DISABLE_JIT). `@Intrinsic.of(python)` declares one."""

    def __init__(self, define, python):
        functools.update_wrapper(self, define, updated=())
        self._define, self._python, self._made = define, python, None

    @classmethod
    def of(cls, python):
        return lambda define: cls(define, python)

    def __repr__(self) -> str:
        return f"<intrinsic {self.__module__}.{self.__qualname__}>"

    def __reduce__(self):
        return _module_kernel, (self.__module__, self.__qualname__)

    @property
    def made(self):
        if self._made is None:
            with _setting_up:
                if self._made is None:
                    _numba()
                    self._made = self._define()
        return self._made

    @property
    def _numba_type_(self):
        from numba.core.registry import cpu_target

        made = self.made
        cpu_target.typing_context.refresh()   # the registry it was declared in, since Numba's last refresh
        return cpu_target.typing_context.resolve_value_type(made)

    def __call__(self, *args):
        return self._python(*args)


_specialized: dict[tuple, Kernel] = {}   # by name, options and bindings


def specialize(template, tag: str, options: dict | None = None, **bindings):
    """A kernel of the plain function `template` in which the global names of `bindings` mean the
    given objects (kernels, constants): a Kernel of a copy of it with `options`.

    Numba freezes globals when compiling, so each binding set is its own compiled function; its
    name `<template>__<tag>_<digest>` keeps the cache entries apart (the cache is keyed by name
    and source file) and the digest, of the bound kernels' names and source files and of the
    bound constants' values, recompiles it when one of them changes (a third-party scheme's law,
    which a bound tick names). The same template, tag,
    options and bindings twice in a process are the same Kernel.
    """
    digest = hashlib.sha256()
    for name in sorted(bindings):
        bound = bindings[name]
        digest.update(name.encode())
        if isinstance(bound, Kernel):   # its name (a specialized one's names its own bindings) and its file
            digest.update(bound.key.encode())
            digest.update(Path(inspect.getfile(bound.py_func)).read_bytes())
        elif getattr(bound, "py_func", None) is not None:
            digest.update(Path(inspect.getfile(bound.py_func)).read_bytes())
        else:   # a constant: Numba freezes its value into the code
            digest.update(f"{type(bound).__qualname__}:{bound!r}".encode())
    qualname = f"{template.__qualname__}__{tag}_{digest.hexdigest()[:12]}"
    key = (f"{template.__module__}.{qualname}", repr(sorted((options or {}).items())),
           tuple((name, id(b) if isinstance(b, Kernel) else (type(b), repr(b))) for name, b in sorted(bindings.items())))
    if key not in _specialized:
        namespace = dict(template.__globals__)
        namespace.update(bindings)
        fn = types.FunctionType(template.__code__, namespace, template.__name__, template.__defaults__,
                                template.__closure__)
        fn.__qualname__ = qualname
        fn.__module__, fn.__doc__ = template.__module__, template.__doc__
        _specialized[key] = Kernel(fn, options or {}, made_by=(template, tag, options, bindings))
    return _specialized[key]


def _respecialize(template, tag, options, bindings) -> Kernel:
    return specialize(template, tag, options, **bindings)
