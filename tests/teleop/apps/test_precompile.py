"""`teleop compile`: the kernels compiled ahead, so that the commands after it compile nothing; and
one compiled exchange serving the in-process run and the networked sites."""

import os
import time
import subprocess
import sys
from pathlib import Path

import pytest

from teleop.apps import precompile
from teleop.apps.cli import main
from teleop.kernels import jit

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"


def _cli(*args: str, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=900)


def _cached(where: Path) -> set[Path]:
    return {p.relative_to(where) for p in where.rglob("*") if p.suffix in (".nbi", ".nbc")}


def test_one_compilation_serves_the_run_and_the_sites_and_teleop_compile_leaves_nothing_to_compile(tmp_path):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    env.pop("NUMBA_CACHE_DIR", None)
    run = ["simulate", str(TEST_B), "--case", "s2", "--duration", "0.1"]
    lockstep = ["launch", str(TEST_B), "--case", "s2", "--clock", "lockstep", "--duration", "0.1", "--rerun", "off"]
    first = _cli(*run, "--out", str(tmp_path / "r1"), env=env)
    assert first.returncode == 0 and "compiling the kernels" in first.stderr, first.stderr
    (where,) = (tmp_path / "cache" / "teleop").iterdir()
    after_run = _cached(where)
    # one compiled exchange for the leader and one for the follower (an index and its code each)
    assert sum("_site_exchange__" in p.name and p.suffix == ".nbc" for p in after_run) == 2
    launch = _cli(*lockstep, "--out", str(tmp_path / "l1"), env=env)
    assert launch.returncode == 0, launch.stderr
    # The sites call the exchanges the run compiled (same types): they compile only their own rest.
    assert not [p for p in _cached(where) - after_run if "_site_exchange__" in p.name]
    out = _cli("compile", str(TEST_B), env=env)
    assert out.returncode == 0, out.stderr
    assert "compiling the kernels of B" in out.stderr and "done in" in out.stdout
    compiled = _cached(where)
    for args in (run, lockstep):
        again = _cli(*args, "--out", str(tmp_path / (args[0] + "2")), env=env)
        assert again.returncode == 0, again.stderr
        assert "compiling the kernels" not in again.stderr
    assert _cached(where) == compiled          # loaded, not compiled
    noted = _cli("compile", str(TEST_B), env=env)
    assert noted.returncode == 0 and "are compiled for this version" in noted.stdout, noted.stdout + noted.stderr


def test_the_commands_are_the_users_own(tmp_path):
    cmds = precompile.commands(TEST_B, ["run.seed=3"], ["B", "pd"], tmp_path)
    assert [c[3] for c in cmds] == ["simulate", "simulate", "launch"]
    assert all(c[:3] == [sys.executable, "-m", "teleop.apps.cli"] for c in cmds)
    assert all(["--set", "run.seed=3"] == c[5:7] for c in cmds)
    assert cmds[1][cmds[1].index("--scheme") + 1] == "pd"
    assert cmds[2][cmds[2].index("--clock") + 1] == "lockstep"
    assert len({c[c.index("--out") + 1] for c in cmds}) == 3


def test_a_compiling_command_that_fails_is_an_error_with_its_last_words(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    fail = [sys.executable, "-c", "import sys; print('the reason', file=sys.stderr); sys.exit(3)"]
    monkeypatch.setattr(precompile, "commands", lambda *a: [[*fail, "simulate"], [*fail, "launch"]])
    assert main(["compile", str(TEST_B)]) == 1
    err = capsys.readouterr().err
    assert "teleop compile: error:" in err and "status 3" in err and "the reason" in err
    assert precompile.compiled_schemes() == set()   # nothing noted as compiled


@pytest.mark.parametrize("args,words", [(["--scheme", "nope"], ["unknown scheme 'nope'"]),
                                        (["--set", "run.nope=1"], ["run.nope=1", "unknown key"])])
def test_a_mistake_is_one_line_before_anything_runs(args, words, monkeypatch, capsys):
    monkeypatch.setattr(precompile, "compile_kernels", lambda *a: pytest.fail("ran"))
    assert main(["compile", str(TEST_B), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err


def test_schemes_noted_are_not_compiled_again(monkeypatch, tmp_path, capsys):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    ran = []
    monkeypatch.setattr(precompile, "compile_kernels", lambda sc, ov, schemes: ran.append(schemes) or 0.0)
    assert main(["compile", str(TEST_B), "--scheme", "A"]) == 0
    assert main(["compile", str(TEST_B), "--scheme", "A"]) == 0
    assert main(["compile", str(TEST_B), "--scheme", "A", "--scheme", "pd"]) == 0
    assert main(["compile", str(TEST_B), "--scheme", "pd", "--force"]) == 0
    assert ran == [["A"], ["A", "pd"], ["pd"]]
    assert precompile.compiled_schemes() == {"A", "pd"}
    assert (jit.cache_location() / precompile.DONE_FILE).is_file()


def test_a_failure_stops_the_commands_still_running(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    marker = tmp_path / "still-running"
    slow = [sys.executable, "-c", f"import time; time.sleep(60); open({str(marker)!r}, 'w')", "launch"]
    fail = [sys.executable, "-c", "import sys, time; time.sleep(0.5); sys.exit(4)", "simulate"]
    monkeypatch.setattr(precompile, "commands", lambda *a: [slow, fail])
    t0 = time.monotonic()
    with pytest.raises(RuntimeError, match="`teleop simulate` failed .*status 4"):
        precompile.compile_kernels(TEST_B, [], ["B"])
    assert time.monotonic() - t0 < 30   # not waited for: stopped
    time.sleep(0.5)
    assert not marker.exists()


def test_a_note_from_another_interpreter_numba_or_cpu_is_not_taken_as_done(monkeypatch, tmp_path):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "cache"))
    done = jit.cache_location() / precompile.DONE_FILE
    done.parent.mkdir(parents=True)
    done.write_text("B 0123456789abcdef\n")
    assert precompile.compiled_schemes() == set()
    precompile._note_compiled(["B"])
    assert precompile.compiled_schemes() == {"B"}
    assert "B 0123456789abcdef" in done.read_text()   # the other's line stays
