"""Waiting in tests: on a condition, with a deadline, never for a fixed time.

`until` polls a condition where the system offers no event to block on (a file growing, a process
appearing); the conditions below read what the processes themselves write as things happen.
"""

import json
import socket
import time
from pathlib import Path

from teleop.site import outputs


def until(condition, timeout_s: float, what: str, poll_s: float = 0.02, procs=()):
    """The first truthy value of condition(), polled every poll_s seconds. AssertionError naming
    `what` once timeout_s has passed, or as soon as one of `procs` (Popen objects) has exited."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = condition()
        if value:
            return value
        exited = [p for p in procs if p.poll() is not None]
        if exited:
            raise AssertionError(f"{what}: a process exited first: "
                                 + ", ".join(f"{p.args!r} with status {p.returncode}" for p in exited))
        if time.monotonic() >= deadline:
            raise AssertionError(f"{what}: not within {timeout_s:g} s")
        time.sleep(poll_s)


def wait_listening(port: int, timeout_s: float = 60.0) -> None:
    """Until a process listens on 127.0.0.1:port (a scheduler starting on a loaded host takes seconds)."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=1).close()
            return
        except OSError:
            assert time.monotonic() < deadline, f"nothing listens on port {port} after {timeout_s:g} s"
            time.sleep(0.1)


def recorded_s(rows: Path, width: int, period_s: float = 1e-3) -> float:
    """Run time a site has recorded in its rows.f64 (teleop.site.outputs.recorded_s; 1 kHz by default)."""
    return outputs.recorded_s(rows, width, period_s)


def events(path: Path) -> list[dict]:
    """The link-state transitions a site has appended to its events.jsonl so far (complete lines)."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    return [json.loads(line) for line in text.splitlines(keepends=True) if line.endswith("\n")]


def safe_stop_after(path: Path, wall_ns: int) -> dict | None:
    """The site's first safe stop at or after wall time wall_ns, from its events.jsonl, if any."""
    return next((e for e in events(path) if e["to"] == "safe_stop" and e["wall_ns"] >= wall_ns), None)
