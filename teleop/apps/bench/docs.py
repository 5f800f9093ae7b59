"""The --docs page: the bench's printed figures, as they print, written into the page between the
lines DOCS_BEGIN and DOCS_END with the time and the number of cores (docs/performance.md). The
whole bench rewrites the whole block; some groups run alone (--only) rewrite their own part of it,
between PART_BEGIN (naming them) and PART_END, and leave the rest as the last whole bench wrote it."""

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
PART_BEGIN = "<!-- bench:part {} -->"
PART_END = "<!-- bench:part end -->"


def _page(page_path: Path, when: str = "") -> str | None:
    """The page's text, or None (one line on stderr) if it cannot be read or holds no block."""
    try:
        page = page_path.read_text()
    except OSError as exc:
        print(f"bench: error: --docs {page_path}: cannot read ({exc.strerror}){when}", file=sys.stderr)
        return None
    if DOCS_BEGIN not in page or DOCS_END not in page:
        print(f"bench: error: --docs {page_path}: no {DOCS_BEGIN!r} ... {DOCS_END!r} block to fill{when}", file=sys.stderr)
        return None
    return page


def fill(page_path: Path, run: Callable[[], int], groups: tuple[str, ...] = ()) -> int:
    """run() with its output both printed and written into the page's block (groups: the groups
    run alone, whose part of the block it writes; none: the whole bench, the whole block); run's
    exit status, or 2 (one line on stderr) for a page that cannot be read or holds no block, then
    not run."""
    if _page(page_path) is None:
        return 2
    lines = io.StringIO()
    with contextlib.redirect_stdout(_Tee(sys.stdout, lines)):
        rc = run()
    # Read again: the page may have been edited while the bench ran (the soak alone takes half an hour).
    page = _page(page_path, " after the run")
    if page is None:
        return rc or 2
    head, rest = page.split(DOCS_BEGIN, 1)
    block, tail = rest.split(DOCS_END, 1)
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    command = "make bench" if not groups else "python -m teleop.apps.bench " + " ".join(f"--only {g}" for g in groups)
    figures = f"`{command}`, {stamp}, on {os.cpu_count()} cores:\n\n```text\n{lines.getvalue()}```\n"
    if groups:
        begin = PART_BEGIN.format(" ".join(groups))
        if begin in block:
            before, after = block.split(begin, 1)
            block = f"{before}{begin}\n{figures}{PART_END}{after.split(PART_END, 1)[1]}"
        else:
            block = f"{block}{begin}\n{figures}{PART_END}\n"
    else:
        block = f"\n{figures}"
    write_text_atomic(page_path, f"{head}{DOCS_BEGIN}{block}{DOCS_END}{tail}")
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
