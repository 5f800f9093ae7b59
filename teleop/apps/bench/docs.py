"""The --docs page: the bench's printed figures, as they print, written into the page between the
lines DOCS_BEGIN and DOCS_END with the time and the number of cores (docs/performance.md)."""

import contextlib
import io
import os
import sys
import time
from pathlib import Path
from typing import Callable

from teleop.results.outputs import write_text_atomic

DOCS_BEGIN = "<!-- bench:begin -->"
DOCS_END = "<!-- bench:end -->"


def fill(page_path: Path, run: Callable[[], int]) -> int:
    """run() with its output both printed and written into the page's block; run's exit status,
    or 2 (one line on stderr) for a page that cannot be read or holds no block, then not run."""
    try:
        page = page_path.read_text()
    except OSError as exc:
        print(f"bench: error: --docs {page_path}: cannot read ({exc.strerror})", file=sys.stderr)
        return 2
    if DOCS_BEGIN not in page or DOCS_END not in page:
        print(f"bench: error: --docs {page_path}: no {DOCS_BEGIN!r} ... {DOCS_END!r} block to fill", file=sys.stderr)
        return 2
    lines = io.StringIO()
    with contextlib.redirect_stdout(_Tee(sys.stdout, lines)):
        rc = run()
    head, rest = page.split(DOCS_BEGIN, 1)
    tail = rest.split(DOCS_END, 1)[1]
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    write_text_atomic(page_path, f"{head}{DOCS_BEGIN}\n`make bench`, {stamp}, on {os.cpu_count()} cores:\n\n```text\n"
                                 f"{lines.getvalue()}```\n{DOCS_END}{tail}")
    return rc


class _Tee(io.TextIOBase):
    """Writes to both streams (the terminal and the page's block)."""

    def __init__(self, *streams):
        self.streams = streams

    def write(self, text: str) -> int:
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self) -> None:
        for s in self.streams:
            s.flush()
