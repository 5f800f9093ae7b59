"""The in-process groups: `inprocess` (simulate() of the 100 s run, one thread and two), `startup`
(`teleop simulate` as a whole command, warm, in a new checkout, not compiled ahead) and `schemes`
(the 100 s run under every built-in scheme)."""

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from teleop.apps.bench.table import RESULTS, SCENARIOS, TEST_B, target
from teleop.apps.bench.tick import median_s
from teleop.config import scenario, system
from teleop.runners import inprocess as runner


def _lone_run(rs, threads: int = 1) -> float:
    """simulate(rs) as a lone command meets it: nothing a run before it decided is kept (its
    network, its sine profiles' samplings). Returns its wall time [s]."""
    runner.forget_networks()
    t0 = time.perf_counter()
    runner.simulate(rs, threads=threads)
    return time.perf_counter() - t0


def bench_inprocess(repeat: int) -> None:
    sc = scenario.load(SCENARIOS / "test_b.toml")
    rs = system.spec(sc, "s2", "B")
    for threads in (1, 2):   # load the compiled kernels
        runner.simulate(system.spec(sc, "s2", "B", duration_s=0.1), threads=threads)
    # One thread (a study's workers) and two (`teleop simulate` where it may use two CPUs), alternated:
    # the host's swings fall on both alike.
    walls = {1: [], 2: []}
    for _ in range(repeat):
        for threads in walls:
            walls[threads].append(_lone_run(rs, threads))
    wall, one = statistics.median(walls[2]), statistics.median(walls[1])
    fine = scenario.load(SCENARIOS / "test_b.toml", [f"run.substeps={2 * sc.run.substeps}"])
    m1 = runner.simulate(rs).metrics
    m2 = runner.simulate(system.spec(fine, "s2", "B")).metrics
    worst = max(abs(m1[k] - m2[k]) / abs(m2[k]) for k in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"))
    print(f"in-process Test B s2, {rs.duration_s:g} s at h = {1e3 / sc.run.exchange_hz / sc.run.substeps:g} ms: "
          f"simulate(threads=2), each site in a thread of its own, median {wall:.3f} s wall over {repeat} runs = "
          f"{rs.duration_s / wall:.0f}x real time (target <= 0.20 s); in one thread {one:.3f} s (ratio "
          f"{one / wall:.2f}, alternated); halving h moves the Figure 8 metrics by at most {100 * worst:.3f} % "
          f"(target < 1 %)")
    target("in-process 100 s Test B s2 (simulate(threads=2))", wall, 0.20, "s", ".3f")
    RESULTS.append(("in-process 100 s Test B s2 in one thread (reference)", f"{one:.3f} s", "-", True))


def _command_s(args: list[str], env: dict | None = None, cwd: Path | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, env=env, cwd=cwd)
    return time.perf_counter() - t0


def bench_startup(repeat: int) -> None:
    """`teleop simulate` of the 100 s run as a user types it, whole command, warm cache (median of
    repeat); a new checkout: a fresh copy of these sources with an empty cache, its set-up's
    `teleop compile` (what make runs once per version of the sources; one run: it is a
    compilation) and then its first command; and the first command of a version nothing compiled
    ahead (no set-up: the command compiles, with its progress line), 0.1 s simulated."""
    import shutil

    from teleop.kernels.jit import PACKAGES, ROOT

    with tempfile.TemporaryDirectory() as tmp:
        args = ["simulate", str(TEST_B), "--case", "s2", "--scheme", "B", "--out", f"{tmp}/s", "--force"]
        _command_s(args)   # the cache of this version of the sources
        wall = statistics.median(_command_s(args) for _ in range(repeat))
        clone = Path(tmp) / "clone"
        for pkg in PACKAGES:   # run from there, python -m imports the copy (the current directory first)
            shutil.copytree(ROOT / pkg, clone / pkg, ignore=shutil.ignore_patterns("__pycache__"))
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}   # the caches below, empty
        new = {**env, "XDG_CACHE_HOME": f"{tmp}/new-cache"}
        setup = _command_s(["compile", str(TEST_B)], new, cwd=clone)
        first = _command_s(["simulate", str(TEST_B), "--duration", "0.1", "--out", f"{tmp}/f"], new, cwd=clone)
        cold = _command_s(["simulate", str(TEST_B), "--duration", "0.1", "--out", f"{tmp}/c"],
                          {**env, "XDG_CACHE_HOME": f"{tmp}/cold-cache"})
    ahead = subprocess.run([sys.executable, "-c", "from teleop.kernels import aot; aot.exports(''); print(aot.status)"],
                           capture_output=True, text=True, check=True).stdout.strip()
    print(f"teleop simulate, Test B s2 100 s, whole command, warm cache: median {wall:.2f} s over {repeat} "
          f"(target <= 1.0 s; the kernels compiled ahead of time: {ahead}); a new checkout: its set-up's teleop compile {setup:.1f} s, then its first command "
          f"(0.1 s simulated) {first:.1f} s (target <= 8 s); the first command of a version not compiled ahead "
          f"(it compiles, 0.1 s simulated): {cold:.1f} s")
    target("teleop simulate 100 s, whole command, warm", wall, 1.0, "s")
    RESULTS.append(("a new checkout's set-up: teleop compile, once per version (reference)", f"{setup:.1f} s", "-",
                    True))
    target("first command in a new checkout, after its set-up", first, 8.0, "s", ".1f")
    RESULTS.append(("first command, nothing compiled ahead (it compiles; reference)", f"{cold:.1f} s", "-", True))


def bench_schemes(repeat: int) -> None:
    """The in-process 100 s run of Test B s2 under every built-in scheme: a scheme's laws are
    compiled into the run (teleop/schemes), so the paper's scheme (B) runs at the speed of the
    inprocess row's one thread, and the others at theirs (in one thread)."""
    from teleop import schemes

    sc = scenario.load(SCENARIOS / "test_b.toml")
    cells = []
    for name in schemes.builtin():
        runner.simulate(system.spec(sc, "s2", name, duration_s=0.1))  # load the compiled kernels
        rs = system.spec(sc, "s2", name)
        cells.append(f"{name} {median_s(lambda: _lone_run(rs), repeat):.3f} s")
    print(f"in-process Test B s2, 100 s, by scheme (median of {repeat}): " + ", ".join(cells))
