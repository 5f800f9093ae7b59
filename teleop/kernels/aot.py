"""The kernels a run calls from Python, compiled ahead of time into one extension module per version
of the sources and host, so that a program which runs only them (`teleop simulate`, a study's worker)
never imports Numba: its import and its first load of cached kernels are ~0.5 s of a command's
start-up, more than the 100 s run itself.

- **Built** by `teleop compile` (`python -m teleop.apps.ahead SCENARIO --scheme S ...`), once its
  JIT compilations are in the cache: a short in-process run of each scheme records every kernel
  it calls from Python with the types of its arguments (teleop.kernels.jit records them), and
  Numba's ahead-of-time compiler (numba.pycc) compiles each of those into an export of the module
  `teleop_aot_<token>`, for this CPU (its name and features, as the JIT targets them) and with
  the kernels' own options (KERNEL_OPTIONS: IEEE division; no runtime where a kernel has none).
  It needs a C compiler; without one the commands go on with Numba's cache.
- **Kept** beside Numba's cache, one directory per host (`where`: cache_dir() / "aot-<host>", the
  host being the interpreter, Numba's installation and the CPU, so that two interpreters sharing
  a cache keep a module each), with a manifest: which export is which kernel for which argument
  types, and the host it was built for (a manifest of another host is not used).
- **Used** by `Kernel.__call__`: a call whose arguments have the recorded types (`argument_types`:
  dtype, dimensions, layout, writability and alignment of each array, the class and fields of
  each tuple) runs the export; any other call, Numba's dispatcher. The export is the same function
  compiled by the same compiler for the same CPU and features, so a run gives the same bits either
  way (tests/teleop/kernels/test_aot.py compares two schemes' runs, arrays and metrics).

TELEOP_AOT=off runs every kernel through Numba (to compare, or to rule the module out), and so
does any of Numba's own settings that change its code (NUMBA_SETTINGS) or NUMBA_CACHE_DIR.
"""

import hashlib
import importlib.machinery
import importlib.util
import json
import os
import threading
import platform
import sys
from pathlib import Path

from teleop.kernels.cache import cache_dir

MODULE = "teleop_aot"       # the module's name, and a build's own suffix: teleop_aot_<token>
DIR = "aot"                 # in teleop.kernels.cache.cache_dir(): DIR-<host> (where)
MANIFEST = "manifest.json"
FORMAT = 2                  # the manifest's layout; a manifest of another is not read
ENV = "TELEOP_AOT"          # "off": every kernel through Numba
# Numba's own settings that change what a kernel compiles to (or turn compilation off, to debug):
# where one is set, every kernel goes through Numba, which honours it.
NUMBA_SETTINGS = ("NUMBA_DISABLE_JIT", "NUMBA_BOUNDSCHECK", "NUMBA_OPT", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES",
                  "NUMBA_DEBUGINFO", "NUMBA_FASTMATH", "NUMBA_DISABLE_INTEL_SVML")
_CPU_VARIES = {"processor", "cpu mhz", "bogomips", "core id", "apicid", "initial apicid", "physical id",
               "siblings", "cpu cores", "cache size"}

_exports: dict[str, dict[str, object]] | None = None   # kernel key -> {argument types -> export}
status = "not looked for yet"   # why the module is used or not, for `teleop compile` and the bench


def host() -> str | None:
    """What an export is valid for beside the sources: the interpreter, Numba's and llvmlite's
    installations, the CPU (the first processor's block of /proc/cpuinfo, its model and features
    whatever the architecture names them, less what varies: its number, clock, cache state). None
    where the CPU cannot be read cheaply (no /proc/cpuinfo): nothing is built or used there."""
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = fh.read().split("\n\n")[0].splitlines()
    except OSError:
        return None
    cpu = [ln for ln in cpu if ln.split(":")[0].strip().lower() not in _CPU_VARIES]
    if not cpu:
        return None
    installs = []
    for name in ("numba", "llvmlite"):
        spec = importlib.util.find_spec(name)
        if spec is None or spec.origin is None:
            return None
        st = os.stat(spec.origin)
        installs.append((spec.origin, st.st_size, st.st_mtime_ns))
    what = (sys.implementation.cache_tag, sys.version, platform.machine(), installs, cpu)
    return hashlib.sha256(repr(what).encode()).hexdigest()[:16]


def where(me: str) -> Path:
    """The directory of the module built for host `me` (host())."""
    return cache_dir() / f"{DIR}-{me}"


def _type(v):
    """What Numba's type of an argument depends on, in plain Python (None: a kind not recorded)."""
    t = type(v)
    if t is float:
        return "f"
    if t is bool:
        return "b"
    if t is int:
        return "i" if -2**63 <= v < 2**63 else None
    if t.__name__ == "ndarray" and t.__module__ == "numpy":
        if v.dtype.fields is not None or v.dtype.hasobject:
            return None
        f = v.flags
        return ("a", v.dtype.str, v.ndim, "C" if f.c_contiguous else "F" if f.f_contiguous else "A", f.writeable,
                f.aligned)
    if isinstance(v, tuple):
        items = tuple(_type(x) for x in v)
        # a namedtuple's fields too: two classes of one name (a module reloaded) may order them otherwise
        return None if None in items else (f"{t.__module__}.{t.__qualname__}", getattr(t, "_fields", None), items)
    return None


def argument_types(args: tuple) -> str | None:
    """The key of a call's argument types in the manifest (None: one of a kind not recorded)."""
    types = tuple(_type(a) for a in args)
    return None if None in types else repr(types)


_loading = threading.Lock()


def exports(key: str) -> dict:
    """The exports of the kernel named `key` ({argument types: function}; empty: none). The module
    is loaded once, whichever thread asks first (a run's helper threads may)."""
    global _exports
    if _exports is None:
        with _loading:
            if _exports is None:
                _exports = _load()
    return _exports.get(key, {})


def _load() -> dict:
    """The module's exports by kernel, or {} with `status` saying why not: any failure to read the
    manifest or load the module leaves every kernel to Numba, never a failed command."""
    global status
    try:
        return _load_module()
    except Exception as exc:  # noqa: BLE001  a damaged module or manifest: Numba's cache instead
        status = f"not used: the module does not load ({type(exc).__name__}: {exc})"
        return {}


def _load_module() -> dict:
    global status
    if os.environ.get(ENV) == "off":
        status = f"not used ({ENV}=off)"
        return {}
    numba_set = [v for v in NUMBA_SETTINGS if v in os.environ]
    if numba_set:
        status = f"not used ({', '.join(numba_set)} set: Numba's settings, which only Numba honours)"
        return {}
    if "NUMBA_CACHE_DIR" in os.environ:
        status = "not used (NUMBA_CACHE_DIR is set: another cache than this version's)"
        return {}
    manifest, here = _manifest()
    if manifest is None:
        status = here
        return {}
    # The module's name is the build's own (teleop_aot_<token>, in the manifest): a manifest read
    # before a rebuild replaced the directory names a file the new one does not hold, so it fails
    # to load rather than pair old names with new exports.
    path = here / manifest["file"]
    try:
        loader = importlib.machinery.ExtensionFileLoader(manifest["module"], str(path))
        module = importlib.util.module_from_spec(
            importlib.util.spec_from_file_location(manifest["module"], path, loader=loader))
        loader.exec_module(module)
    except (ImportError, OSError) as exc:
        status = f"not used: {path} does not load ({exc})"
        return {}
    table: dict[str, dict[str, object]] = {}
    for entry in manifest["exports"]:
        table.setdefault(entry["kernel"], {})[entry["types"]] = getattr(module, entry["name"])
    status = f"used: {len(manifest['exports'])} exports of {', '.join(manifest['schemes'])} ({path})"
    return table


def _manifest() -> tuple[dict | None, Path | str]:
    """(this host's manifest, its directory), or (None, why there is none usable here)."""
    me = host()
    if me is None:
        return None, "not used: this platform has no /proc/cpuinfo to key the module by"
    here = where(me)
    try:
        manifest = json.loads((here / MANIFEST).read_text())
    except FileNotFoundError:
        return None, f"not built for this version of the sources and this host ({here})"
    except (OSError, ValueError) as exc:
        return None, f"not used: {here / MANIFEST} unreadable ({exc})"
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT or manifest.get("host") != me:
        return None, f"not used: built for another interpreter, Numba, CPU or layout ({here})"
    return manifest, here


def built_schemes() -> set[str]:
    """The schemes whose run the module of this version holds, if it is usable on this host."""
    manifest, _ = _manifest()
    return set(manifest.get("schemes", [])) if manifest is not None else set()
