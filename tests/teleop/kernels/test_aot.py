"""The kernels a run calls from Python, compiled ahead of time (teleop.kernels.aot): a run of them
imports no Numba and gives Numba's bits; a call of other argument types, or a module built for
another host, goes to Numba."""

import collections
import json
import os
import pickle
import shutil
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from teleop.apps import precompile
from teleop.errors import RunFailure
from teleop.kernels import aot, jit

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"

RUN = """
import json
import sys
import numpy as np
from teleop.config import scenario, system
from teleop.kernels import aot, jit
from teleop.runners import inprocess
sc = scenario.load(sys.argv[1], [])
arrays, metrics = {}, {}
for scheme in ("B", "wave"):
    for threads in (1, 2):   # the run in one thread, and the sites in a thread each
        result = inprocess.simulate(system.spec(sc, "s2", scheme, duration_s=2.0), threads=threads)
        arrays.update({f"{scheme}{threads}_{k}": v for k, v in result.trajectory.items()})
        metrics[f"{scheme}{threads}"] = {k: v for k, v in result.metrics.items() if k != "events"}
np.savez(sys.argv[2], **arrays)
with open(sys.argv[2] + ".json", "w") as fh:
    json.dump(metrics, fh, sort_keys=True)
print("numba" in sys.modules, aot.status)
"""


def _env(cache: Path, **extra) -> dict:
    env = {**os.environ, "XDG_CACHE_HOME": str(cache), **extra}
    env.pop("NUMBA_CACHE_DIR", None)
    env.pop(aot.ENV, None)
    return env | extra


def _seeded_cache(tmp_path: Path) -> Path:
    """A cache of its own, holding a copy of this version's Numba cache where there is one (what
    the build needs compiled is then loaded, not compiled again); never its module."""
    cache = tmp_path / "cache"
    mine = jit.cache_dir()
    if mine.is_dir():
        shutil.copytree(mine, cache / "teleop" / mine.name, ignore=shutil.ignore_patterns(aot.DIR, "aot-*"))
    return cache


def test_a_run_compiled_ahead_imports_no_numba_and_gives_numbas_bits(tmp_path):
    cache = _seeded_cache(tmp_path)
    build = subprocess.run([sys.executable, "-m", "teleop.apps.ahead", str(TEST_B), "--scheme", "B", "--scheme",
                            "wave"], cwd=ROOT, env=_env(cache), capture_output=True, text=True, timeout=900, check=False)
    assert build.returncode == 0, build.stderr
    assert "kernels of B, wave compiled ahead" in build.stdout
    runs = {}
    for name, extra in (("ahead", {}), ("numba", {aot.ENV: "off"})):
        out = subprocess.run([sys.executable, "-c", RUN, str(TEST_B), str(tmp_path / f"{name}.npz")], cwd=ROOT,
                             env=_env(cache, **extra), capture_output=True, text=True, timeout=900, check=False)
        assert out.returncode == 0, out.stderr
        runs[name] = out.stdout.split(" ", 1)
    assert runs["ahead"][0] == "False" and runs["ahead"][1].startswith("used: ") and " exports of B, wave " in runs["ahead"][1]
    assert runs["numba"][0] == "True" and "TELEOP_AOT=off" in runs["numba"][1]
    ahead, jitted = np.load(tmp_path / "ahead.npz"), np.load(tmp_path / "numba.npz")
    assert sorted(ahead.files) == sorted(jitted.files) and len(ahead.files) > 2 * 45
    assert [k for k in ahead.files if ahead[k].tobytes() != jitted[k].tobytes()] == []
    for scheme in ("B", "wave"):   # two threads, one
        one = [k for k in ahead.files if k.startswith(f"{scheme}1_")]
        two = {k: f"{scheme}2_{k.split('_', 1)[1]}" for k in one}
        assert one and [k for k in one if ahead[k].tobytes() != ahead[two[k]].tobytes()] == []
    # the metrics (the link reports' KS distance among them, an export too), to the last digit
    assert (tmp_path / "ahead.npz.json").read_text() == (tmp_path / "numba.npz.json").read_text()


ARRAYS = st.builds(
    lambda dtype, shape, order, step, writeable: _array(dtype, shape, order, step, writeable),
    st.sampled_from([np.float64, np.float32, np.int64, np.int32, np.bool_]),
    st.lists(st.integers(0, 3), min_size=0, max_size=3), st.sampled_from("CF"), st.sampled_from([1, 2]),
    st.booleans())


def _array(dtype, shape, order, step, writeable):
    a = np.zeros([n * step for n in shape[:1]] + shape[1:], dtype=dtype, order=order)
    a = a[::step] if a.ndim else a
    a.flags.writeable = writeable
    return a


Pair = collections.namedtuple("Pair", "a b")
VALUES = st.recursive(
    st.one_of(ARRAYS, st.floats(allow_nan=False), st.integers(-2**63, 2**63 - 1), st.booleans()),
    lambda inner: st.one_of(st.tuples(inner, inner).map(lambda t: Pair(*t)), st.lists(inner, max_size=3).map(tuple)),
    max_leaves=6)


@given(VALUES, VALUES)
def test_the_argument_types_are_the_same_only_where_numba_types_the_same(a, b):
    """A call runs an export only where Numba would have typed its arguments as the export's:
    equal keys imply equal Numba types (different ones may still share a type: they go to Numba)."""
    ka, kb = aot.argument_types((a,)), aot.argument_types((b,))
    assert ka is not None and kb is not None
    if ka == kb:
        assert numba.typeof(a) == numba.typeof(b)


def test_what_is_not_recorded_has_no_key():
    assert aot.argument_types((np.float64(1.0),)) is None
    assert aot.argument_types((2**64,)) is None
    assert aot.argument_types((np.zeros(2, dtype=[("x", "f8")]),)) is None
    assert aot.argument_types(([1.0],)) is None


@jit.kernel
def _twice(x):
    return 2.0 * x


def test_a_call_runs_the_export_of_its_argument_types_and_numba_for_others(monkeypatch):
    calls = []
    key = aot.argument_types((np.zeros(3),))
    monkeypatch.setattr(aot, "_exports", {_twice.key: {key: lambda x: calls.append(x) or "export"}})
    k = jit.Kernel(_twice.py_func, {})   # a kernel not yet called
    assert k(np.zeros(3)) == "export" and len(calls) == 1
    assert k(np.zeros((3, 2))[:, 0]).tolist() == [0.0, 0.0, 0.0] and len(calls) == 1   # strided: Numba's
    assert k(1.5) == 3.0


def test_a_module_built_for_another_host_or_turned_off_is_not_used(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.delenv(aot.ENV, raising=False)
    where = aot.where(aot.host())
    where.mkdir(parents=True)
    manifest = {"format": aot.FORMAT, "host": "another", "module": "teleop_aot_x", "file": "teleop_aot_x.so",
                "schemes": ["B"],
                "exports": [{"kernel": _twice.key, "types": "()", "name": "k0"}]}
    (where / aot.MANIFEST).write_text(json.dumps(manifest))
    monkeypatch.setattr(aot, "_exports", None)
    assert aot.exports(_twice.key) == {} and "another interpreter, Numba, CPU" in aot.status
    assert aot.built_schemes() == set()
    (where / aot.MANIFEST).write_text(json.dumps({**manifest, "host": aot.host()}))
    assert aot.built_schemes() == {"B"}
    monkeypatch.setattr(aot, "_exports", None)
    assert aot.exports(_twice.key) == {} and "does not load" in aot.status   # no such file
    monkeypatch.setenv(aot.ENV, "off")
    monkeypatch.setattr(aot, "_exports", None)
    assert aot.exports(_twice.key) == {} and aot.status == f"not used ({aot.ENV}=off)"


def test_a_damaged_manifest_or_numbas_own_settings_leave_every_kernel_to_numba(monkeypatch, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    for name in ("NUMBA_CACHE_DIR", aot.ENV, *aot.NUMBA_SETTINGS):
        monkeypatch.delenv(name, raising=False)
    where = aot.where(aot.host())
    where.mkdir(parents=True)
    for text in ("[1, 2]", json.dumps({"format": aot.FORMAT, "host": aot.host()}), "{"):
        (where / aot.MANIFEST).write_text(text)
        monkeypatch.setattr(aot, "_exports", None)
        assert aot.exports(_twice.key) == {} and aot.status.startswith("not used")
    monkeypatch.setenv("NUMBA_DISABLE_JIT", "1")
    monkeypatch.setattr(aot, "_exports", None)
    assert aot.exports(_twice.key) == {} and "NUMBA_DISABLE_JIT set" in aot.status


def test_a_kernel_keeps_its_functions_name_and_takes_keywords():
    assert _twice.__name__ == "_twice" and _twice.__wrapped__ is _twice.py_func
    assert _twice(x=2.0) == 4.0


def test_kernels_pickle_as_themselves():
    from teleop import schemes
    from teleop.runners import inprocess

    run = inprocess.run_kernel(schemes.get("B"))
    assert pickle.loads(pickle.dumps(run)) is run
    assert pickle.loads(pickle.dumps(_twice)) is _twice
    made = jit.Kernel(_twice.py_func, {})   # not the module's kernel of that name: by value
    again = pickle.loads(pickle.dumps(made))
    assert again is not made and again.key == made.key and again(1.0) == 2.0


def test_teleop_compile_goes_on_when_nothing_can_be_compiled_ahead(monkeypatch, capsys, tmp_path):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(precompile, "compiled_schemes", lambda: {"B"})

    def no_compiler(*a):
        raise RunFailure("error: command 'gcc' failed: No such file or directory")   # as compile_ahead raises it

    monkeypatch.setattr(precompile, "compile_ahead", no_compiler)
    assert precompile.main(TEST_B, [], ["B"]) == 0
    out = capsys.readouterr()
    assert "are compiled for this version" in out.out
    assert "not compiled ahead of time" in out.err and "'gcc' failed" in out.err
