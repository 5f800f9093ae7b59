"""`teleop compile`: the kernels of this version of the sources compiled once, ahead of the first
command (what `make` runs at set-up and the image build runs into the image).

A run compiles what it calls (Numba, at its first call) and keeps it in the cache of this version
of the sources (teleop.kernels.jit), so compiling ahead means running, briefly, every kind of
process the product has: an in-process run of each scheme asked for (the run kernel: both sites'
exchanges and the link's decisions) and a lockstep launch of the first (the proxy's link kernels
and each site's exchange as its process calls it). They are started side by side, because each is
one compilation on one core; together they take about as long as the longest. The commands are
the user's own (`teleop simulate`, `teleop launch`), so what is compiled is what they call.
"""

import subprocess
import sys
import tempfile
import time
from pathlib import Path

from teleop.kernels import jit

WARM_DURATION_S = 0.05   # simulated seconds per command: long enough to call every kernel
DONE_FILE = "compiled-schemes.txt"   # in the cache: a line per scheme compiled by this command


def compiled_schemes() -> set[str]:
    """The schemes `teleop compile` has compiled into this version's cache."""
    done = jit.cache_location() / DONE_FILE
    return set(done.read_text().split()) if done.is_file() else set()


def _note_compiled(schemes: list[str]) -> None:
    done = jit.cache_location() / DONE_FILE
    done.parent.mkdir(parents=True, exist_ok=True)
    tmp = done.with_suffix(".tmp")
    tmp.write_text("".join(f"{s}\n" for s in sorted(compiled_schemes() | set(schemes))))
    tmp.replace(done)


def commands(scenario: Path, overrides: list[str], settings: list[str], out: Path) -> list[list[str]]:
    """The commands that compile the kernels: an in-process run per setting, then a lockstep launch
    of the first setting (listed longest first: they are started in this order)."""
    sets = [a for o in overrides for a in ("--set", o)]
    cli = [sys.executable, "-m", "teleop.apps.cli"]
    runs = []
    for k, setting in enumerate(settings):
        runs.append([*cli, "simulate", str(scenario), *sets, "--setting", setting, "--duration", str(WARM_DURATION_S),
                     "--out", str(out / f"simulate-{k}")])
    runs.append([*cli, "launch", str(scenario), *sets, "--setting", settings[0], "--clock", "lockstep", "--duration",
                 str(WARM_DURATION_S), "--rerun", "off", "--out", str(out / "launch")])
    return runs


def compile_kernels(scenario: Path, overrides: list[str], settings: list[str], jobs: int = 2) -> float:
    """Run `commands` at most `jobs` at a time; returns the wall time [s]. A command that fails
    raises RuntimeError with its last lines of error (nothing else is kept: the runs are scratch)."""
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="teleop-compile-") as tmp:
        pending = commands(scenario, overrides, settings, Path(tmp))
        running: list[tuple[list[str], subprocess.Popen]] = []
        while pending or running:
            while pending and len(running) < jobs:
                cmd = pending.pop(0)
                running.append((cmd, subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                                       text=True)))
            cmd, proc = running.pop(0)
            _, err = proc.communicate()
            if proc.returncode != 0:
                for _, other in running:
                    other.kill()
                    other.wait()
                tail = "\n".join(err.strip().splitlines()[-5:])
                raise RuntimeError(f"`teleop {cmd[3]}` failed while compiling the kernels (status "
                                   f"{proc.returncode}):\n{tail}")
    return time.perf_counter() - t0


def main(scenario: Path, overrides: list[str], settings: list[str], force: bool = False) -> int:
    """Compile the kernels of `settings` (scheme names) unless this command has done it before into
    this version's cache (force: again, whatever the cache says)."""
    where = jit.cache_location()
    if not force and set(settings) <= compiled_schemes():
        print(f"teleop compile: the kernels of {', '.join(settings)} are compiled for this version of the sources "
              f"({where}); --force compiles again")
        return 0
    print(f"teleop compile: compiling the kernels of {', '.join(settings)} for this version of the sources into "
          f"{where} (in-process and lockstep runs side by side), once...", file=sys.stderr, flush=True)
    wall = compile_kernels(scenario, overrides, settings)
    _note_compiled(settings)
    print(f"teleop compile: done in {wall:.1f} s; every command of this version loads them from {where}")
    return 0
