"""docs/operator.md's courses: each `teleop simulate` command of its Courses section run as written
(full length, into the test's directory) prints the course line the page shows under it. The
section's other command (a person's launch) runs shortened with every documented command
(tests/test_docs_commands.py)."""

import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
PAGE = ROOT / "docs" / "operator.md"


def _section() -> str:
    text = PAGE.read_text()
    return text[text.index("## Courses"):text.index("\n## ", text.index("## Courses") + 1)]


def test_the_courses_commands_print_the_documented_lines(tmp_path):
    section = _section()
    commands = [ln for ln in re.findall(r"^teleop simulate .*$", section, flags=re.M)]
    shown = [ln for ln in re.findall(r"^course: .*$", section, flags=re.M)]
    assert len(commands) == len(shown) == 2, (commands, shown)
    for command, line in zip(commands, shown):
        args = shlex.split(command)
        out = args.index("--out") + 1
        args[out] = str(tmp_path / args[out])
        proc = subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args[1:]], cwd=ROOT, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.splitlines()[-1] == line, (command, proc.stdout)
