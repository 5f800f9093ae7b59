"""The ready screen of a person's trial: a page in the participant's browser, served by the trial
runner for the whole call (teleop/operator/loopback.py: 127.0.0.1, a token, the Origin checked),
and the same prompt on the experimenter's terminal. Whichever answers first starts the condition.

    GET  /?token=T            the page (teleop/trials/page/: plain HTML, CSS and JS)
    GET  /page/NAME?token=T   its script and style sheet
    GET  /state?token=T       what the page shows, as JSON (Screen.state)
    POST /ready?token=T       {"position": k}: the participant is ready for condition k (1 first);
                              403 from another origin, 409 if the screen is not waiting for k

The page polls /state. On its Ready it posts /ready and, once the condition's leader serves its
console (its run directory's leader/console.url), opens that console with `next=` this page: the
console comes back here when its run ends (teleop/operator/page/console.js), to the next
condition's ready screen, and at the end to "done, thank you". A condition that failed is said on
the next screen, and the trial goes on as the runner does.

The terminal: Enter starts the condition, q (and Enter) stops the trial before it (the same command
resumes it); the end of the terminal's input leaves the page to answer. Ctrl-C stops it as ever.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
from pathlib import Path

from teleop.operator.loopback import LoopbackServer
from teleop.results.outputs import staging
from teleop.trials.runner import say
from teleop.trials.spec import Condition, Trial

PAGE = Path(__file__).with_name("page")
FILES = {"ready.js": "application/javascript", "ready.css": "text/css"}
MAX_BODY = 1024          # bytes: a Ready is ~20
POLL_S = 0.25            # how often the waiting runner looks for an answer (Ctrl-C is taken at once)
FAREWELL_S = 5.0         # at the end, how long the server waits for the page to fetch the last screen
QUIT = ("q", "quit")


def console_url(run_dir: Path) -> str | None:
    """The console a condition's leader serves while its run is staged, None before it does."""
    for stage in staging(run_dir):
        url = stage / "leader" / "console.url"
        if url.is_file():
            text = url.read_text().strip()
            if text:
                return text
    return None


class Screen:
    """The ready screen of one participant's call, as a context manager (serving while open).

    The runner calls ready() before each condition it runs (True: start it, False: stop here),
    ended() after it and finished() at the end; the page shows `state`, swapped whole on each
    change (the server's thread reads it; one reference, no lock)."""

    def __init__(self, trial: Trial, participant: str, port: int = 0, stdin=None):
        self.trial, self.participant = trial, participant
        self.server = LoopbackServer("trial: ready page", port, MAX_BODY)
        self.stdin = stdin
        self.answers: queue.Queue = queue.Queue()   # ("page", position) or ("terminal", line; None at its end)
        self.failed: list[dict] = []
        self.last: dict | None = None
        self.run_dir: Path | None = None
        self.fetched = 0          # the newest state version a page has fetched
        self._version = 0
        self._set(self._state("starting"))
        self._terminal_over = False

    @property
    def url(self) -> str:
        return self.server.url

    def __enter__(self) -> "Screen":
        self.server.serve(self._routes)
        stdin = self.stdin if self.stdin is not None else sys.stdin
        threading.Thread(target=self._read_terminal, args=(stdin,), name="trial-terminal", daemon=True).start()
        say(f"the participant's ready page (open it in their browser, for the whole trial): {self.url}")
        return self

    def __exit__(self, *exc) -> None:
        if exc[0] is None and self.fetched:   # the page shows the last screen before the server goes
            deadline = time.monotonic() + FAREWELL_S
            while self.fetched < self._version and time.monotonic() < deadline:
                time.sleep(0.05)
        self.server.close()

    # The runner's side (its main thread).
    def ready(self, condition: Condition, position: int, total: int, run_dir: Path) -> bool:
        """Wait for the participant's Ready (the page, or Enter on the terminal): True; q on the
        terminal: False. position: 0 first."""
        while not self.answers.empty():   # what was pressed while the last condition ran is not an answer
            self.answers.get_nowait()
        self._set(self._state("ready", condition, position, total))
        say(f"{self.participant}, next: condition {position + 1} of {total}, {condition.name} (course "
            f"{condition.course}, scheme {condition.scheme}, profile {condition.profile}, "
            f"{condition.spec.duration_s:g} s)")
        say("the participant presses Ready on the page; or press Enter here to start it, or q and Enter to stop "
            "here (the same command resumes with it)")
        while True:
            try:
                who, what = self.answers.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if who == "page":
                if what != position + 1:
                    continue
                say(f"{self.participant} is ready (the page)")
                break
            if what is None:
                if not self._terminal_over:
                    self._terminal_over = True
                    say("the terminal's input has ended: the page's Ready starts the condition (Ctrl-C stops)")
                continue
            if what in QUIT:
                return False
            break
        self.run_dir = run_dir
        self._set(self._state("running", condition, position, total))
        return True

    def ended(self, condition: Condition, position: int, error: str | None) -> None:
        """The condition's run is over (error: why it failed, None if it completed)."""
        self.last = {"position": position + 1, "condition": condition.name, "error": error}
        if error is not None:
            self.failed.append(self.last)

    def finished(self, stopped: bool) -> None:
        """No condition is left (done), or the terminal stopped the trial (stopped)."""
        self.run_dir = None
        self._set(self._state("stopped" if stopped else "done"))

    # What the page shows.
    def _state(self, phase: str, condition: Condition | None = None, position: int | None = None,
               total: int | None = None) -> dict:
        return {"phase": phase, "participant": self.participant, "trial": self.trial.name,
                "total": total if total is not None else len(self.trial.conditions),
                "position": None if position is None else position + 1,
                "condition": None if condition is None else condition.name,
                "shown": [] if condition is None else condition.shown(self.trial.show),
                "console": None, "last": self.last, "failed": list(self.failed)}

    def _set(self, state: dict) -> None:
        self._version += 1
        self.state = {**state, "version": self._version}

    def _read_terminal(self, stdin) -> None:
        for line in iter(stdin.readline, ""):
            self.answers.put(("terminal", line.strip().lower()))
        self.answers.put(("terminal", None))

    # The server's side (its thread).
    def _routes(self, app) -> None:
        self.server.add_page(app, PAGE, FILES, lambda request: "default-src 'self'; img-src data:")
        app.router.add_get("/state", self._get_state)
        app.router.add_post("/ready", self._post_ready)

    async def _get_state(self, request):
        from aiohttp import web

        state, run_dir = self.state, self.run_dir
        if state["phase"] == "running" and run_dir is not None:
            state = {**state, "console": console_url(run_dir)}
        self.fetched = max(self.fetched, state["version"])
        return web.json_response(state, headers={"Cache-Control": "no-store"})

    async def _post_ready(self, request):
        from aiohttp import web

        if not self.server.origin_ok(request):
            raise web.HTTPForbidden(text="foreign origin")
        try:
            position = json.loads(await request.text())["position"]
            if not isinstance(position, int) or isinstance(position, bool):
                raise TypeError
        except (ValueError, KeyError, TypeError):
            raise web.HTTPBadRequest(text='a Ready is {"position": k}') from None
        state = self.state
        if state["phase"] != "ready" or position != state["position"]:
            raise web.HTTPConflict(text=f"not waiting for condition {position}")
        self.answers.put(("page", position))
        return web.json_response({"ready": position})
