"""`teleop operators` and --operator: the sources listed, a wrong one refused in one line."""

from pathlib import Path

import pytest

from teleop.apps.cli import main

ROOT = Path(__file__).resolve().parents[3]
TEST_B = str(ROOT / "scenarios" / "test_b.toml")


def test_operators_lists_every_source(capsys):
    assert main(["operators"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[0] for ln in lines] == ["script", "course", "replay", "console", "device"]
    assert all(ln.split()[1] == "live" for ln in lines[3:]) and "simulate" in lines[0] and "simulate" in lines[1]


@pytest.mark.parametrize("command, source, words", [
    ("simulate", "console2", ["--operator: unknown operator source 'console2'", "known: script, course, replay, console, device"]),
    ("simulate", "device:auto", ["teleop simulate takes script, course or replay:RUN_DIR"]),
    ("simulate", "course", ["test_b.toml: [task] goal: [operator] source = 'course' drives a course: it needs a goal"]),
    ("simulate", "course:fast", ["the source 'course' takes no argument"]),
    ("simulate", "replay:/nonexistent/run", ["replay:/nonexistent/run: no operator stream there"]),
    ("launch", "device:auto", ["a live source needs --clock realtime"]),
    ("launch", "device", ["device needs a device, device:auto or device:/dev/input/eventN"]),
])
def test_a_wrong_source_is_one_line_naming_it(capsys, tmp_path, command, source, words):
    extra = ["--clock", "lockstep"] if command == "launch" else []
    assert main([command, TEST_B, "--duration", "1", "--operator", source, "--out", str(tmp_path / "r"), *extra]) == 2
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "compiling the kernels" not in ln]
    assert len(err) == 1 and all(w in err[0] for w in words), err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("extra, words", [
    (["--operator", "console", "--console-bind", "nowhere"], ["--console-bind nowhere: not an IP address"]),
    (["--console-bind", "0.0.0.0"], ["--console-bind 0.0.0.0: the run's operator source is 'script', not the console"]),
    (["--operator", "console", "--console-bind", "0.0.0.0", "--insecure"],
     ["--console-bind 0.0.0.0: a console other machines can reach serves TLS", "not with --insecure"]),
])
def test_a_console_bind_that_cannot_be_served_is_one_line(capsys, tmp_path, extra, words):
    assert main(["launch", TEST_B, "--duration", "1", "--out", str(tmp_path / "r"), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and all(w in err[0] for w in words), err
    assert not (tmp_path / "r").exists()
