"""The teleop command: outputs of a good run, and one clear line for every user mistake."""

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop.apps.cli import main

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
TEST_B = str(SCENARIOS / "test_b.toml")


def test_simulate_writes_metrics_trajectory_and_figures(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", TEST_B, "--case", "s1", "--scheme", "A", "--duration", "2", "--seed", "3", "--out", str(out),
                 "--figures"]) == 0
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w", "case", "scheme", "T1", "T2",
                "alpha_m", "alpha_s", "seed", "duration"):
        assert key in m
    assert (m["case"], m["scheme"], m["T1"], m["T2"], m["seed"], m["duration"]) == ("s1", "A", 0.1, 0.8, 3, 2.0)
    traj = np.load(out / "trajectory.npz")
    for key in ("t", "q_m", "qdot_m", "z_s", "zdot_s", "v_s", "v_y", "pose", "tau_m", "u_s", "e_m", "e_s",
                "r_m", "r_s", "d1", "d2", "W_m_norm", "W_s_norm"):
        assert key in traj.files
    assert traj["t"].shape == (2000,) and np.all(np.diff(traj["t"]) > 0.9e-3)
    assert {p.name for p in out.glob("*.png")} == {"evolution.png", "weights.png", "path.png", "link.png"}


def test_simulate_draws_figures_only_when_asked(tmp_path):
    out = tmp_path / "run"
    assert main(["simulate", TEST_B, "--duration", "1", "--out", str(out)]) == 0
    assert (out / "metrics.json").exists() and not list(out.glob("*.png"))


def test_sweep_writes_table_rows_and_figure(tmp_path):
    out = tmp_path / "c"
    sc = str(SCENARIOS / "test_c.toml")
    assert main(["sweep", sc, "--seeds", "2", "--jobs", "1", "--duration", "1", "--out", str(out),
                 "--set", 'sweep.cases=["s0", "s6"]']) == 0
    rows = json.loads((out / "test_c.json").read_text())["rows"]
    assert len(rows) == 2 * 3 * 2
    assert "| s6 |" in (out / "test_c.md").read_text()
    assert (out / "figure8.png").stat().st_size > 10_000


@pytest.mark.parametrize("argv, message", [
    (["simulate", "nope.toml"], "nope.toml: no such scenario file"),
    (["simulate", TEST_B, "--case", "s9"], "unknown case 's9'"),
    (["simulate", TEST_B, "--set", "follower.kappa=1"], "unknown key 'kappa' in [follower]"),
    (["simulate", TEST_B, "--set", "nosuch.x=1"], "unknown table 'nosuch'"),
    (["simulate", TEST_B, "--set", "follower.m=heavy"], "[follower] m: expected a number, got 'heavy'"),
    (["simulate", TEST_B, "--strict", "--set", "delay.d2=constant:0.5"], "d2: delay 0.5 s at t = 0 s exceeds the bound T2 = 0.4 s"),
    (["simulate", TEST_B, "--set", "delay.strict=true", "--set", "delay.d1=sine:mean=0.5,amp=0.2,period=0.5"], "d1: delay rate"),
    (["simulate", TEST_B, "--set", "delay.d1=wobble:3"], "unknown kind 'wobble'"),
    (["check", TEST_B, "--case", "s7"], "unknown case 's7'"),
    (["check", TEST_B, "--scheme", "nosuch"], "unknown scheme 'nosuch' (known: A, B, pd, wave, tdpa"),
])
def test_user_errors_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, message):
    out = tmp_path / "out"
    if argv[0] == "simulate":
        argv = argv + ["--out", str(out), "--duration", "1"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_bad_toml_names_the_file(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text("[run\nduration_s = 1\n")
    assert main(["check", str(bad)]) == 2
    assert f"{bad}: not valid TOML" in capsys.readouterr().err
    bad.write_bytes(b"[run]\nname = \"\xff\"\n")   # not UTF-8
    assert main(["check", str(bad)]) == 2
    assert f"{bad}: not valid TOML (not UTF-8 text)" in capsys.readouterr().err


def test_occupied_output_is_not_overwritten(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main(["simulate", TEST_B, "--duration", "1", "--out", str(out)]) == 2
    assert "not empty (use --force" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "precious"


def test_no_traceback_from_the_console_script(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "teleop.apps.cli", "simulate", TEST_B, "--case", "s9", "--out",
                           str(tmp_path / "x")], capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr and "unknown case 's9'" in proc.stderr


def test_check_prints_every_condition(capsys):
    assert main(["check", str(SCENARIOS / "test_c.toml"), "--case", "s6"]) == 0
    out = capsys.readouterr().out
    assert out.count("s6 ") == 3 * 6
    assert "P+d" in out and "beta_m > gamma_C / alpha_m" in out


def test_check_takes_every_scheme_and_says_what_certifies_it(capsys):
    assert main(["check", TEST_B, "--case", "s2", "--scheme", "B"]) == 0
    out = capsys.readouterr().out
    assert out.count("s2 ") == 6 and "scheme B" not in out
    assert main(["check", TEST_B, "--case", "s2", "--scheme", "wave"]) == 0
    out = capsys.readouterr().out
    assert "s2 " not in out   # no table of (35) for it
    assert "scheme wave: the conditions (35)" in out and "do not certify it" in out and "Niemeyer" in out


def test_setting_is_the_old_name_of_scheme_in_every_program():
    """--setting sets what --scheme sets: in teleop's commands and in the sites' and the proxy's
    flags (teleop/net/flags.py)."""
    from teleop.apps.cli import build_parser
    from teleop.site.loop import add_site_args

    parser = build_parser()
    for argv in (["simulate", TEST_B, "--out", "x"], ["launch", TEST_B, "--out", "x"], ["check", TEST_B]):
        assert parser.parse_args([*argv, "--setting", "pd"]).scheme == "pd", argv
        assert parser.parse_args([*argv, "--scheme", "pd"]).scheme == "pd", argv
    assert parser.parse_args(["compile", TEST_B, "--scheme", "A", "--setting", "pd"]).schemes == ["A", "pd"]
    site = argparse.ArgumentParser()
    add_site_args(site)
    assert site.parse_args(["--scenario", TEST_B, "--run-id", "r", "--out", "x", "--insecure", "--setting", "B"]).scheme == "B"
    assert "(--setting: its old name)" in site.format_help()


def test_every_option_of_every_command_says_what_it_does():
    from teleop.apps.cli import build_parser

    def commands(parser):
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield name, sub
                    for inner, subsub in commands(sub):
                        yield f"{name} {inner}", subsub

    silent = [f"teleop {name} {action.option_strings[0]}" for name, sub in commands(build_parser())
              for action in sub._actions
              if action.option_strings and action.help is None and not isinstance(action, argparse._HelpAction)]
    assert silent == []


def test_netem_bad_profile_files_and_dropouts_are_one_line(tmp_path, capsys):
    # The conversion itself: tests/netem/test_control.py.
    bad = tmp_path / "bad.toml"
    bad.write_text('delay = "constant:0.1"\njitter = 3\n')
    rc = main(["netem", "set", str(bad), "--run-id", "x"])
    assert rc == 2 and "unknown key 'jitter'" in capsys.readouterr().err
    rc = main(["simulate", str(Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"),
               "--dropout", "d2:5", "--out", str(tmp_path / "o")])
    assert rc == 2 and "--dropout" in capsys.readouterr().err and not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv", [
    ["netem", "set", "--run-id", "x", "--direction", "d2", "constant:0.2", "--connect", "tcp/netem:7447"],
    ["netem", "set", "constant:0.2", "--run-id", "x", "--direction", "d2", "--connect", "tcp/netem:7447"],
])
def test_netem_set_takes_the_profile_before_or_after_the_options(argv):
    from teleop.apps.cli import build_parser

    a = build_parser().parse_args(argv)
    assert (a.action, a.profile, a.direction, a.run_id, a.connect) == ("set", "constant:0.2", "d2", "x", ["tcp/netem:7447"])
