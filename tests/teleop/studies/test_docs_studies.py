"""Every command docs/studies.md shows is run here, made short: a `teleop study` gets its study
file with 1 s runs and each axis cut to its first two values (the same cut file for the same
study, so a documented --resume finishes the documented run), `teleop sweep` gets `--duration 1
--seeds 1`; every --out goes to the test's own directory (the same documented path, the same
directory); `--cluster tcp://127.0.0.1:8786` goes to a scheduler and a worker this test starts.
The docker-compose lines are run by tests/e2e/test_study.py. A teleop command of the page that
none of this handles fails the test."""

import json
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from cluster import dask_cluster

from teleop.studies import spec, table

ROOT = Path(__file__).resolve().parents[3]
PAGE = ROOT / "docs" / "studies.md"


def _commands() -> list[str]:
    found, fenced = [], False
    for line in PAGE.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif fenced and line.strip().startswith(("teleop ", "python -m", "make ")):
            found.append(line.strip())
    return found


def _cut(study: Path, tmp: Path) -> Path:
    """The study with 1 s runs and the first two values of each axis."""
    data = tomllib.loads(study.read_text())
    head, axes = data["study"], data["axes"]
    head["scenario"] = str(spec.load(study).scenario.resolve())
    head["duration_s"] = 1
    lines = ["[study]"]
    for key, value in head.items():
        if key == "dropout":
            lines.append(f'dropout = {{direction = "{value["direction"]}", start_s = 0.5}}')
        elif key != "set":
            lines.append(f"{key} = {spec.toml_value(value)}")
    lines.append("[axes]")
    for axis in spec.load(study).axes:
        lines.append(f"{json.dumps(axis.key)} = {spec.toml_value(list(axis.values[:2]))}")
    out = tmp / "cut" / study.name
    out.parent.mkdir(exist_ok=True)
    out.write_text("\n".join(lines) + "\n")
    return out


@pytest.fixture
def scheduler():
    """tcp://127.0.0.1:PORT of a scheduler with one worker, both processes of this test."""
    with dask_cluster(workers=1) as address:
        yield address


def test_every_command_of_the_page_runs(tmp_path, scheduler):
    commands = _commands()
    assert any(c.startswith("teleop study") for c in commands) and any("--cluster" in c for c in commands)
    for command in commands:
        args = shlex.split(command)
        assert args[0] == "teleop" and args[1] in ("study", "sweep"), f"docs/studies.md: no test runs {command!r}"
        out = args[args.index("--out") + 1]
        args[args.index("--out") + 1] = str(tmp_path / "runs" / out)
        if args[1] == "study":
            args[2] = str(_cut(ROOT / args[2], tmp_path))
            if "--cluster" in args:
                args[args.index("--cluster") + 1] = scheduler
        else:
            args += ["--duration", "1", "--seeds", "1"]
        proc = subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args[1:]], cwd=ROOT, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, f"{command}: exit {proc.returncode}\n{proc.stderr[-3000:]}"
        assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
        result = tmp_path / "runs" / out
        if args[1] == "study":
            rows = table.read(result / table.RESULTS)
            assert rows and all(r["error"] is None for r in rows), command
            if "--resume" in args:
                assert re.search(r"\b0 run now", proc.stdout), proc.stdout   # the documented run had finished it
        else:
            assert (result / "test_c.json").is_file() and (result / "figure8.png").is_file()
