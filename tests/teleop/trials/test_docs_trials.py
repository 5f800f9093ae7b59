"""Every command docs/trials.md shows is run here, in order, made short: a `teleop trial` gets its
trial file with 1 s runs (a copy in the test's directory, its paths made absolute), every --out
and --summary goes to the test's own directory (the same documented path, the same directory).
The orders the page tabulates are the ones the commands print. A command of the page that none of
this handles fails the test; so does a documented command line that no longer parses."""

import json
import re
import shlex
import subprocess
import sys
import tomllib
from pathlib import Path

from teleop.apps.cli import build_parser
from teleop.trials import spec, summary, table

ROOT = Path(__file__).resolve().parents[3]
PAGE = ROOT / "docs" / "trials.md"


def _commands() -> list[str]:
    """The page's commands: the lines of its fenced blocks that start as one, but for ```text
    blocks (what a program printed)."""
    found, fence = [], None
    for line in PAGE.read_text().splitlines():
        if line.lstrip().startswith("```"):
            fence = line.strip() if fence is None else None
        elif fence is not None and fence != "```text" and line.strip().startswith(("teleop ", "python -m", "make ")):
            found.append(line.strip())
    return found


def _cut(trial: Path, tmp: Path) -> Path:
    """The trial with 1 s runs, its courses and profile files named by absolute paths."""
    text = trial.read_text()
    data = tomllib.loads(text)
    text = re.sub(r"^duration_s = .*$", "duration_s = 1", text, flags=re.M)
    for name in [*data.get("courses", {}).values(), *data.get("profiles", {}).values()]:
        if isinstance(name, str) and (name.endswith(".toml") or name.endswith(".csv")):
            text = text.replace(json.dumps(name), json.dumps(str((trial.parent / name).resolve())))
    out = tmp / "cut" / trial.name
    out.parent.mkdir(exist_ok=True)
    out.write_text(text)
    return out


def _documented_orders() -> dict[str, list[str]]:
    """participant -> order, from the page's table of the example's orders."""
    rows = re.findall(r"^\| (\d+) \| (\w+) \| ([\w\-, ]+) \|$", PAGE.read_text(), flags=re.M)
    return {participant: order.split(", ") for _, participant, order in rows}


def test_every_command_of_the_page_runs(tmp_path):
    commands = _commands()
    assert any(c.startswith("teleop trial scenarios/") for c in commands)
    assert any("--summary" in c for c in commands)
    orders = _documented_orders()
    example = spec.load(ROOT / "scenarios" / "trials" / "example.toml")
    assert orders == {p: [c.name for c in example.order(k)] for k, p in enumerate(example.participants)}
    ran = []
    for command in commands:
        args = shlex.split(command)
        assert args[0] == "teleop" and args[1] == "trial", f"docs/trials.md: no test runs {command!r}"
        build_parser().parse_args(args[1:])   # as documented, it parses
        for option in ("--out", "--summary"):
            if option in args:
                args[args.index(option) + 1] = str(tmp_path / args[args.index(option) + 1])
        if "--summary" not in args:
            args[2] = str(_cut(ROOT / args[2], tmp_path))
            args += ["--rerun", "off", "--record", "summary"]
        proc = subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args[1:]], cwd=ROOT, capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, f"{command}: exit {proc.returncode}\n{proc.stderr[-3000:]}"
        assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
        if "--participant" in args:
            participant = args[args.index("--participant") + 1]
            ran.append(participant)
            assert f"trial: {participant} (index {len(ran) - 1}): {', '.join(orders[participant])}" in proc.stderr
        out = Path(args[args.index("--out" if "--out" in args else "--summary") + 1])
        rows = table.read(out)
        assert len(rows) == 4 * len(ran) and all(r["error"] is None for r in rows), command
        assert (out / summary.FIGURE).is_file() and (out / summary.SUMMARY).is_file()
