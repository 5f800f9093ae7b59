"""The kernel cache: keyed by the sources, shared by every checkout of the same sources."""

import shutil
import subprocess
import sys
from pathlib import Path

from teleop.kernels import jit

ROOT = Path(__file__).resolve().parents[3]



def _run_in(tree: Path, cache_home: Path) -> tuple[str, int, int]:
    """Compile-or-load one kernel from the sources in `tree`; (cache dir, cache hits, misses)."""
    code = (
        "import numpy as np\n"
        "from teleop.config import scenario, system\n"
        "from leader_site import manipulator\n"
        "from teleop.kernels import jit\n"
        f"sc = scenario.load({str(tree / 'scenarios' / 'test_b.toml')!r}, [])\n"
        "p = sc.leader\n"
        "manipulator.kinetic_energy(p, np.zeros(2), np.ones(2))\n"
        "s = manipulator.kinetic_energy.stats\n"
        "print(jit.cache_dir(), sum(s.cache_hits.values()), sum(s.cache_misses.values()))\n"
    )
    env = {"PATH": "/usr/bin:/bin", "HOME": str(cache_home), "XDG_CACHE_HOME": str(cache_home),
           "PYTHONPATH": str(tree)}
    out = subprocess.run([sys.executable, "-c", code], cwd=tree, env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    where, hits, misses = out.stdout.split()
    return where, int(hits), int(misses)


def _copy_sources(dst: Path) -> Path:
    for pkg in (*jit.PACKAGES, "scenarios"):
        shutil.copytree(ROOT / pkg, dst / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return dst


def test_a_second_checkout_of_the_same_sources_reuses_the_compiled_kernels(tmp_path):
    cache = tmp_path / "cache"
    a = _copy_sources(tmp_path / "a")
    b = _copy_sources(tmp_path / "b")
    dir_a, hits_a, misses_a = _run_in(a, cache)
    dir_b, hits_b, misses_b = _run_in(b, cache)
    assert dir_a == dir_b
    assert (hits_a, misses_a) == (0, 1)        # compiled in the first checkout
    assert (hits_b, misses_b) == (1, 0)        # loaded in the second one


def test_changed_kernel_sources_get_a_cache_of_their_own(tmp_path):
    cache = tmp_path / "cache"
    a = _copy_sources(tmp_path / "a")
    b = _copy_sources(tmp_path / "b")
    ss = b / "follower_site" / "skid_steer.py"
    ss.write_text(ss.read_text() + "\n# changed\n")
    dir_a, _, _ = _run_in(a, cache)
    dir_b, hits_b, misses_b = _run_in(b, cache)
    assert dir_a != dir_b
    assert (hits_b, misses_b) == (0, 1)


KERNEL_MODULE = '''
from teleop.kernels.jit import kernel


@kernel
def twice(x):
    return 2.0 * x
'''


def _collector_around_a_kernel(module_dir: Path, cache: Path) -> tuple[bool, bool, int]:
    """In a program that turned the collector off (as teleop.apps.start does), the first call of a
    kernel: whether the collector collected meanwhile, whether it is on after, and how many times
    Numba compiled the kernel."""
    code = ("import gc\ngc.disable()\nimport kern\nbefore = sum(g['collections'] for g in gc.get_stats())\n"
            "kern.twice(1.0)\nran = sum(g['collections'] for g in gc.get_stats()) > before\n"
            "print(ran, gc.isenabled(), sum(kern.twice.stats.cache_misses.values()))\n")
    env = {"PATH": "/usr/bin:/bin", "HOME": str(cache), "NUMBA_CACHE_DIR": str(cache),
           "PYTHONPATH": f"{module_dir}:{ROOT}"}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    ran, on, misses = out.stdout.split()
    return ran == "True", on == "True", int(misses)


def test_numba_compiles_with_the_collector_on_and_leaves_it_as_it_was(tmp_path):
    """teleop.errors.started: a program starts with the collector off; Numba's compiler makes
    garbage in cycles, so a compilation has it on (jit's listener) and then off again; a load from
    the cache leaves it off throughout."""
    (tmp_path / "kern.py").write_text(KERNEL_MODULE)
    assert _collector_around_a_kernel(tmp_path, tmp_path / "cache") == (True, False, 1)    # compiled
    assert _collector_around_a_kernel(tmp_path, tmp_path / "cache") == (False, False, 0)   # loaded
