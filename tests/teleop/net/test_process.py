"""Process lifecycle: SIGTERM's exit deferred past a held block, fd 1 pointed at stderr."""

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from teleop.net import process

REPO = Path(__file__).resolve().parents[3]


def test_a_sigterm_inside_a_held_block_exits_at_its_end() -> None:
    """process.SIGTERM_HELD: a site hands its rows to its file and its recording both or
    neither; a SIGTERM meanwhile raises its SystemExit(143) once the outermost block is done."""
    before = signal.getsignal(signal.SIGTERM)
    process.install_sigterm_handler()
    done = []
    try:
        with pytest.raises(SystemExit) as exit_:
            with process.SIGTERM_HELD:
                with process.SIGTERM_HELD:   # nested: the outermost end decides
                    signal.raise_signal(signal.SIGTERM)   # its Python handler has run when this returns
                    assert process.SIGTERM_HELD.pending == signal.SIGTERM
                    done.append("inner")
                done.append("outer")
        assert exit_.value.code == 143 and done == ["inner", "outer"]
        assert process.SIGTERM_HELD.pending is None
        with pytest.raises(SystemExit) as exit_:   # outside a held block: at once
            signal.raise_signal(signal.SIGTERM)
        assert exit_.value.code == 143
    finally:
        signal.signal(signal.SIGTERM, before)


def test_stdout_to_stderr_sends_what_follows_to_stderr_what_was_buffered_to_stdout() -> None:
    child = textwrap.dedent("""
        import os, sys
        from teleop.net import process
        print("buffered", end=" ")
        process.stdout_to_stderr()
        print("after", flush=True)
        os.write(1, b"fd1")
    """)
    done = subprocess.run([sys.executable, "-c", child], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                          capture_output=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout == b"buffered " and done.stderr == b"after\nfd1"
