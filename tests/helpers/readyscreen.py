"""A person's trial in the tests (docs/trials.md): its trial file (CONSOLE: two conditions of 3 s on
test_b, schemes A and B, the console as the operator, one participant, P1), the experimenter's
terminal (Terminal) and the runner waiting on the ready screen (Waiting)."""

import os
import threading
from pathlib import Path

import waits

ROOT = Path(__file__).resolve().parents[2]
CONSOLE = f"""[trial]
operator = "console"
duration_s = 3
case = "s0"
participants = ["P1"]
show = ["course", "duration_s"]
[trial.set]
"operator.timeout_s" = 0.3
[profiles]
near = "constant:0.05"
[courses]
b = "{ROOT / "scenarios" / "test_b.toml"}"
[product]
profile = ["near"]
scheme = ["A", "B"]
course = ["b"]
"""


class Terminal:
    """The experimenter's terminal: a pipe the test writes lines to (close: the end of its input)."""

    def __init__(self):
        r, w = os.pipe()
        self.stdin, self.w = os.fdopen(r), os.fdopen(w, "w")

    def type(self, line: str) -> None:
        self.w.write(line + "\n")
        self.w.flush()

    def close(self) -> None:
        self.w.close()


class Waiting:
    """screen.ready(...) on a thread, as the runner's main thread waits on it."""

    def __init__(self, s, condition, position: int, run_dir: Path, total: int = 2):
        self.answer = None
        self.thread = threading.Thread(target=lambda: setattr(self, "answer", s.ready(condition, position, total, run_dir)),
                                       daemon=True)
        self.thread.start()
        waits.until(lambda: s.state["phase"] == "ready" and s.state["position"] == position + 1, 5.0, "the ready screen")

    def result(self) -> bool:
        self.thread.join(5.0)
        assert not self.thread.is_alive(), "ready() still waits"
        return self.answer
