"""`teleop compile`: the kernels of this version of the sources compiled once, ahead of the first
command (what `make` runs at set-up and the image build runs into the image).

A run compiles what it calls (Numba, at its first call) and keeps it in the cache of this version
of the sources (teleop.kernels.jit), so compiling ahead means running, briefly, every kind of
process the product has: an in-process run of each scheme asked for (the run kernel: both sites'
exchanges and the link's decisions) and a lockstep launch of the first (the proxy's link kernels
and each site's exchange as its process calls it). They are started side by side, because each is
one compilation on one core; together they take about as long as the longest. The commands are
the user's own (`teleop simulate`, `teleop launch`), so what is compiled is what they call.

The schemes compiled are noted in the cache (DONE_FILE), each with a fingerprint of what else
Numba's cache depends on (the Python and Numba versions, the CPU, the kernel sources): a note
made by another of those is not taken as done.

Then the kernels a run calls from Python are compiled ahead of time (teleop.kernels.aot), for
every scheme noted: a command that runs only them does not import Numba. That needs a C compiler;
where it fails, the commands use Numba's cache, and this command says so and why.
"""

import fcntl
import hashlib
import os
import platform
import subprocess
import sys
import tempfile
import time
from contextlib import contextmanager
from pathlib import Path

from teleop.errors import RunFailure
from teleop.kernels import jit
from teleop.results.outputs import write_text_atomic

WARM_DURATION_S = 0.05   # simulated seconds per command: long enough to call every kernel
DONE_FILE = "compiled-schemes.txt"   # in the cache: "scheme fingerprint" per line
STOP_S = 10.0            # how long a command that must stop is given to stop its own processes
POLL_S = 0.1             # how often the running commands are looked at


def fingerprint() -> str:
    """What a compiled kernel is valid for beside the sources: interpreter, Numba, CPU."""
    import llvmlite.binding as llvm
    import numba

    what = (sys.version_info[:2], numba.__version__, platform.machine(), llvm.get_host_cpu_name(),
            llvm.get_host_cpu_features().flatten(), jit.cache_dir().name)
    return hashlib.sha256(repr(what).encode()).hexdigest()[:16]


def _done_file() -> Path:
    return jit.cache_location() / DONE_FILE


def compiled_schemes() -> set[str]:
    """The schemes `teleop compile` has compiled into this cache, for this interpreter, Numba and CPU."""
    mine = fingerprint()
    try:
        lines = _done_file().read_text().splitlines()
    except FileNotFoundError:
        return set()
    return {parts[0] for parts in map(str.split, lines) if len(parts) == 2 and parts[1] == mine}


@contextmanager
def _locked():
    """The note, read and rewritten by one `teleop compile` at a time."""
    lock = _done_file().with_suffix(".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with open(lock, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _note_compiled(schemes: list[str]) -> None:
    done, mine = _done_file(), fingerprint()
    with _locked():
        # Another interpreter's lines stay (the cache of one version of the sources is shared).
        keep = {ln.strip() for ln in done.read_text().splitlines() if ln.strip()} if done.is_file() else set()
        write_text_atomic(done, "".join(f"{ln}\n" for ln in sorted(keep | {f"{s} {mine}" for s in schemes})))


def commands(scenario: Path, overrides: list[str], schemes: list[str], out: Path) -> list[list[str]]:
    """The commands that compile the kernels, in the order they are started: an in-process run per
    scheme, then a lockstep launch of the first scheme."""
    sets = [a for o in overrides for a in ("--set", o)]
    cli = [sys.executable, "-m", "teleop.apps.cli"]
    runs = []
    for k, scheme in enumerate(schemes):
        runs.append([*cli, "simulate", str(scenario), *sets, "--scheme", scheme, "--duration", str(WARM_DURATION_S),
                     "--out", str(out / f"simulate-{k}")])
    runs.append([*cli, "launch", str(scenario), *sets, "--scheme", schemes[0], "--clock", "lockstep", "--duration",
                 str(WARM_DURATION_S), "--rerun", "off", "--out", str(out / "launch")])
    return runs


def compile_kernels(scenario: Path, overrides: list[str], schemes: list[str], jobs: int = 2) -> float:
    """Run `commands` at most `jobs` at a time; returns the wall time [s]. The first that fails
    raises RunFailure with its last lines of error, and the others are stopped (nothing else is
    kept: the runs are scratch)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="teleop-compile-", ignore_cleanup_errors=True) as tmp:
        pending = list(enumerate(commands(scenario, overrides, schemes, Path(tmp))))
        running: list[tuple[list[str], subprocess.Popen, Path]] = []
        try:
            while pending or running:
                while pending and len(running) < jobs:
                    k, cmd = pending.pop(0)
                    err = Path(tmp) / f"stderr-{k}.log"   # a file: a pipe nobody reads could fill
                    with open(err, "wb") as fh:
                        running.append((cmd, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=fh), err))
                ended = [r for r in running if r[1].poll() is not None]
                if not ended:
                    time.sleep(POLL_S)
                for cmd, proc, err in ended:
                    running.remove((cmd, proc, err))
                    if proc.returncode != 0:
                        tail = "\n".join(err.read_text(errors="replace").strip().splitlines()[-5:])
                        raise RunFailure(f"`teleop {cmd[3]}` failed while compiling the kernels (status "
                                           f"{proc.returncode}):\n{tail}")
        finally:
            for _, other, _ in running:   # stopped as a user's Ctrl-C would: a launch stops its processes
                other.terminate()
                try:
                    other.wait(timeout=STOP_S)
                except subprocess.TimeoutExpired:
                    other.kill()
                    other.wait()
    return time.perf_counter() - t0


def compile_ahead(scenario: Path, overrides: list[str], schemes: list[str]) -> str:
    """teleop.apps.ahead's build of `schemes`, in a process of its own (it imports Numba and its
    ahead-of-time compiler; TELEOP_AOT=off: it loads no module of before) and under the cache's
    lock (one build at a time); returns its line, or raises RunFailure with its last lines of
    error (at once where there is no C compiler)."""
    from teleop.apps import ahead
    from teleop.kernels import aot

    if ahead.c_compiler() is None:
        raise RunFailure(f"no C compiler ({os.environ.get('CC', 'cc')}) on PATH")
    sets = [a for o in overrides for a in ("--set", o)]
    cmd = [sys.executable, "-m", "teleop.apps.ahead", str(scenario), *sets,
           *(a for s in schemes for a in ("--scheme", s))]
    with _locked():
        out = subprocess.run(cmd, capture_output=True, text=True, check=False, env={**os.environ, aot.ENV: "off"})
    if out.returncode != 0:
        tail = "\n".join(out.stderr.strip().splitlines()[-3:])
        raise RunFailure(tail or f"status {out.returncode}")
    return out.stdout.strip()


def main(scenario: Path, overrides: list[str], schemes: list[str], force: bool = False) -> int:
    """Compile the kernels of `schemes` (scheme names) unless this command has done it before into
    this version's cache (force: again, whatever the cache says), then the module of the kernels a
    run calls from Python, for every scheme noted, unless it holds them all already."""
    from teleop.kernels import aot

    where = jit.cache_location()
    if not force and set(schemes) <= compiled_schemes():
        print(f"teleop compile: the kernels of {', '.join(schemes)} are compiled for this version of the sources "
              f"({where}); --force compiles again")
    else:
        print(f"teleop compile: compiling the kernels of {', '.join(schemes)} for this version of the sources into "
              f"{where} (in-process and lockstep runs side by side), once...", file=sys.stderr, flush=True)
        wall = compile_kernels(scenario, overrides, schemes)
        _note_compiled(schemes)
        print(f"teleop compile: done in {wall:.1f} s; every command of this version loads them from {where}")
    ahead = sorted(compiled_schemes() | set(schemes))
    if "NUMBA_CACHE_DIR" in os.environ or (not force and set(ahead) <= aot.built_schemes()):
        return 0
    t0 = time.perf_counter()
    try:
        line = compile_ahead(scenario, overrides, ahead)
    except RunFailure as exc:
        print(f"teleop compile: the kernels a run calls from Python were not compiled ahead of time (commands "
              f"import Numba and load them from its cache instead, ~0.5 s more each): {exc}", file=sys.stderr)
        return 0
    print(f"teleop compile: {line} in {time.perf_counter() - t0:.1f} s")
    return 0
