"""Every command docs/schemes.md shows, run as written but short: `--duration` 0.5 s (and one
seed for a sweep), outputs in a temporary directory, and `pip install` into a target directory
the later commands get on their path (tests/test_docs_commands.py runs the page's `teleop` lines
too, but not the one that needs the example installed: it starts with `pip`)."""

import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PAGE = ROOT / "docs" / "schemes.md"


def commands() -> list[list[str]]:
    blocks = re.findall(r"```sh\n(.*?)```", PAGE.read_text(), re.S)
    # `a && b` is two commands, run in order (the install, then the run that needs it).
    return [shlex.split(part) for block in blocks for line in block.splitlines() if line.strip()
            for part in line.split(" && ")]


def test_the_page_shows_commands() -> None:
    names = [c[:2] for c in commands()]
    assert ["teleop", "schemes"] in names and ["teleop", "sweep"] in names and ["pip", "install"] in names


def test_every_documented_command_runs(tmp_path: Path) -> None:
    env = dict(os.environ)
    for argv in commands():
        if argv[:2] == ["pip", "install"]:
            source = tmp_path / "src" / Path(argv[2]).name
            shutil.copytree(ROOT / argv[2], source)
            target = tmp_path / "site"
            subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                            "--target", str(target), str(source)], check=True, capture_output=True)
            env["PYTHONPATH"] = os.pathsep.join([str(target), env.get("PYTHONPATH", "")])
            continue
        assert argv[0] == "teleop", argv
        args = list(argv[1:])
        if "--out" in args:
            i = args.index("--out")
            args[i + 1] = str(tmp_path / "out" / Path(args[i + 1]).name)
        if args[0] in ("simulate", "launch", "sweep"):
            args += ["--duration", "0.5"]
        if args[0] == "sweep":
            args += ["--seeds", "1"]
        res = subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=900)
        assert res.returncode == 0, (argv, res.stderr[-2000:])
