"""Every user mistake ends in exit status 2 and one line naming what and where: no traceback, no
output left behind (issue 13); a bug is told apart from them (exit status 1, its traceback in a file)."""

import socket
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from teleop.apps.cli import main

ROOT = Path(__file__).resolve().parents[3]
TEST_B = str(ROOT / "scenarios" / "test_b.toml")


def _one_line_error(capsys, *words: str) -> str:
    # (The one-off notice that a cold kernel cache is being compiled is not part of the error.)
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "compiling the kernels" not in ln]
    assert len(err) == 1 and "Traceback" not in err[0], err
    for w in words:
        assert w in err[0], (w, err[0])
    return err[0]


@pytest.mark.parametrize("command", ["simulate", "launch"])
def test_an_output_directory_that_cannot_be_made(command, capsys):
    assert main([command, TEST_B, "--duration", "1", "--out", "/proc/x"]) == 2
    _one_line_error(capsys, "--out /proc/x", "cannot be created")
    assert not list(Path("/proc").glob(".x.*"))


def test_an_output_path_under_a_file(tmp_path, capsys):
    (tmp_path / "f").write_text("")
    assert main(["simulate", TEST_B, "--duration", "1", "--out", str(tmp_path / "f" / "run")]) == 2
    _one_line_error(capsys, "--out", "cannot be created")


@pytest.mark.parametrize("command,scenario", [("simulate", TEST_B), ("launch", TEST_B),
                                              ("sweep", str(ROOT / "scenarios" / "test_c.toml"))])
def test_an_absurd_duration_is_refused_naming_the_memory(command, scenario, tmp_path, capsys):
    assert main([command, scenario, "--duration", "1e9", "--out", str(tmp_path / "run")]) == 2
    _one_line_error(capsys, "--duration 1e+09", "PiB of memory", "available")
    assert not (tmp_path / "run").exists()


def test_unreadable_files(tmp_path, capsys):
    assert main(["simulate", str(tmp_path), "--out", str(tmp_path / "run")]) == 2
    _one_line_error(capsys, str(tmp_path), "cannot read")
    profile = tmp_path / "p.toml"
    profile.mkdir()
    assert main(["netem", "set", str(profile), "--run-id", "x", "--insecure"]) == 2
    _one_line_error(capsys, "p.toml: cannot read the profile file")
    certs = tmp_path / "certs"
    certs.mkdir()
    assert main(["launch", TEST_B, "--duration", "1", "--secure", str(certs), "--out", str(tmp_path / "r")]) == 2
    _one_line_error(capsys, "--secure: missing", "netem.pem")


@pytest.mark.parametrize("program", ["netem", "leader_site"])
def test_a_port_in_use(program, tmp_path):
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        endpoint = f"tcp/127.0.0.1:{busy.getsockname()[1]}"
        extra = ["--direct"] if program == "leader_site" else []
        p = subprocess.run([sys.executable, "-m", program, "--scenario", TEST_B, "--run-id", "x", "--insecure",
                            "--listen", endpoint, "--out", str(tmp_path / "o"), *extra],
                           capture_output=True, text=True, timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if "warning: --insecure" not in ln]
    assert p.returncode == 2 and len(lines) == 1, p.stderr
    assert f"--listen {endpoint}" in lines[0] and "in use" in lines[0]
    assert not (tmp_path / "o").exists()


def test_an_unreachable_viewer(tmp_path, capsys):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        dead = f"rerun+http://127.0.0.1:{s.getsockname()[1]}/proxy"
    assert main(["simulate", TEST_B, "--duration", "1", "--rerun", "connect", dead, "--out", str(tmp_path / "r")]) == 2
    _one_line_error(capsys, "--rerun connect", dead)


def test_an_internal_fault_is_a_bug_not_a_mistake_exit_1_and_its_traceback_in_a_file(tmp_path, capsys,
                                                                                      monkeypatch):
    """A ValueError that no check of the input raised (a NaN metric, a broken invariant) is the
    program's fault: exit 1, one line naming the file with the whole traceback (a temporary one:
    the run directory is written whole or not at all)."""
    from teleop.runners import inprocess

    def broken_invariant(*args, **kwargs):
        raise ValueError("injected fault")

    monkeypatch.setattr(inprocess, "simulate", broken_invariant)
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    assert main(["simulate", TEST_B, "--duration", "0.1", "--out", str(tmp_path / "run")]) == 1
    line = _one_line_error(capsys, "teleop simulate: internal error: ValueError: injected fault",
                           "a bug, not your input; the traceback is in ")
    trace = Path(line.rsplit(" ", 1)[1].rstrip(")"))
    assert trace.parent == tmp_path and trace.name.startswith("teleop-simulate-")
    text = trace.read_text()
    assert text.startswith("Traceback") and "broken_invariant" in text and "injected fault" in text
    assert not (tmp_path / "run").exists()
