"""The web console: a page in the operator's browser that drives the leader (`--operator console`
or `console:PORT`), served by aiohttp from a process of its own beside the leader's
(teleop/operator/console_server.py: no interpreter, so no GIL, shared with the leader's loop).

    GET /?token=T          the page (teleop/operator/page/: plain HTML, CSS and JS, no CDN); with
                           &next=URL (a page on this machine: a trial's ready page) it goes there
                           once the run has ended
    GET /page/NAME?token=T its scripts and style sheet
    GET /ws?token=T        the WebSocket: the page's messages in, the leader's status out (30 Hz)

Security (teleop/operator/loopback.py): the server binds 127.0.0.1 unless the launch names another
address (--console-bind), which it then serves over TLS with the leader's certificate of the run.
Every request carries the run's token (a random URL-safe string, compared in constant time) or
gets 403; the WebSocket upgrade also checks that Origin is the page's own (the scheme and the Host
the browser asked for), so another site's page in the same browser cannot drive. The first page
to connect controls; every other page is a viewer (it sees the status, its input is ignored)
until the controlling page has gone, when the next page to connect controls.

The page's messages, JSON objects by `kind`:

    input   {"axes": [...], "buttons": [...], "enable": bool, "t_ms": when the input was read (the
            page's clock, epoch ms)}: at each of its frames and at each input event (controller only)
    ghost   {"on": bool}: this page wants the follower's own report (the experimenter's ghost)
    redraw  {"hz": the page's redraws in its last second, counted with requestAnimationFrame}

An input is stamped on the leader's clock at its arrival less the time it waited on the way beyond
the least any input of this page has (arrival − t_ms, both clocks read on arrival; the least is
the transit when nothing queued): a burst that sat in a queue keeps its age, so the safety rules'
timeout drops it instead of applying it late (teleop/operator/safety.py). The server passes each
input to the leader over their socket pair, and the tick takes the newest that has arrived without
ever waiting for the server (one poll(2) when nothing has). A closed socket and a hidden page (which sends a release, then nothing) are hands
off within the input timeout.

The role message, at connect, carries what the page needs to read its keys and stick, and the
course it draws (teleop/operator/course.py: gates, obstacles, goal; null without [task]).

The status each page gets is the leader's (teleop/operator/live.py), with the follower's own
report (its true pose) only for a page that asked for the ghost, and for the controlling page the
gamepad's rumble when one is due (teleop/operator/feedback.py). At close the console leaves
CONSOLE_FILE beside the stream: the pages it served and the redraw rates they reported.
"""

from __future__ import annotations

import ipaddress
import json
import math
import select
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

from teleop.operator import OperatorError, console_server as server
from teleop.operator.course import geometry
from teleop.operator.loopback import Serving
from teleop.operator.safety import Sample

URL_FILE, CONSOLE_FILE = "console.url", "console.json"
START_S = 30.0     # the server process's start, import of aiohttp included, on a loaded machine
CLOSE_S = 10.0     # its close (its pages told, its port released)


class ConsoleSource:
    """The console as a LiveSource (teleop/operator/sources.py), for the run's Scenario sc: its
    server process (teleop/operator/console_server.py) and the leader's end of their socket."""

    def __init__(self, port: int, sc, out: Path | None = None, serving: Serving = Serving()):
        m = sc.operator_mapping()
        self.out, self.serving = out, serving
        # What the page needs to turn its keys and stick into the device's axes (mapping.py).
        self.setup = {"tau_max": sc.operator.tau_max_Nm, "enable_button": m.enable_button, "keys": m.keys.as_dict(),
                      "layout": {c: [getattr(m, c).axis, getattr(m, c).invert] for c in ("drive", "turn")},
                      "course": geometry(sc.task)}
        self.url = self.token = None
        self.port = port                        # the one asked for (0: any), then the one bound
        self.status: dict | None = None         # the leader's newest (LiveOperator.tick), none before its first tick
        self.redraws: list[dict] = []           # every page's redraw reports: {"t_s", "hz", "role"}
        self.pages = 0
        self.clock: Callable[[], float] | None = None
        self._started_ns = 0                    # CLOCK_MONOTONIC at start: what arrived before is not taken
        self._sent_t = -math.inf                # the tick time of the last status sent
        self._link: socket.socket | None = None
        self._process: subprocess.Popen | None = None
        self._poller = select.poll()

    def serve(self) -> None:
        """Start the server process and wait until it listens (before the run's clock starts:
        importing aiohttp and binding take a moment the ticks must not wait for); leave the URL in
        out/URL_FILE. A port it cannot bind, or a certificate it cannot load, is an OperatorError."""
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._link = mine
        try:
            self._process = subprocess.Popen([sys.executable, "-m", "teleop.operator.console_server",
                                              str(theirs.fileno())], pass_fds=(theirs.fileno(),))
        finally:
            theirs.close()
        s = self.serving
        mine.send(server.pack("setup", port=self.port, bind=s.bind, cert=s.cert and str(s.cert),
                              key=s.key and str(s.key), page=self.setup))
        mine.settimeout(START_S)
        try:
            m = server.unpack(mine.recv(server.MAX_LINK_MESSAGE) or server.pack("error", why="it exited"))
        except TimeoutError:
            m = {"k": "error", "why": f"it did not listen within {START_S:g} s"}
        if m["k"] != "ready":
            self._stop()
            raise OperatorError(m["why"])
        mine.setblocking(False)
        self._poller.register(mine, select.POLLIN)
        self.url, self.port, self.token = m["url"], m["port"], m["token"]
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / URL_FILE).write_text(self.url + "\n")

    # The LiveSource protocol: called by the leader's loop.
    def start(self, clock: Callable[[], float]) -> None:
        self.clock = clock   # input before this (the run not started) is not taken
        self._started_ns = time.monotonic_ns()

    def poll(self) -> Sample | None:
        """The newest input the server has passed on since the last poll, stamped on the leader's
        clock at its arrival at the server (less the time it waited on the way); the pages' redraw
        reports and connections noted. A poll finding nothing costs one poll(2)."""
        newest = None
        while self._poller.poll(0):
            try:
                data = self._link.recv(server.MAX_LINK_MESSAGE)
            except (BlockingIOError, InterruptedError):
                break
            if not data:   # the server is gone: no more input (the hands come off by the timeout)
                self._poller.unregister(self._link)
                break
            m = server.unpack(data)
            if m["k"] == "page":
                self.pages += 1
                continue
            if self.clock is None or m.get("mono_ns", 0) < self._started_ns:
                continue
            t_s = self.clock() - (time.monotonic_ns() - m["mono_ns"]) * 1e-9
            if m["k"] == "input":
                newest = Sample(t_s - m["queued_s"], tuple(m["axes"]), tuple(m["buttons"]), m["enable"], m["t_ms"])
            elif m["k"] == "redraw":
                self.redraws.append({"t_s": t_s, "hz": m["hz"], "role": m["role"]})
        return newest

    def show(self, status: dict) -> None:
        """Keep the status; send it to the server at twice the pages' rate (STATUS_HZ)."""
        self.status = status
        if status["t_s"] - self._sent_t >= 0.5 / server.STATUS_HZ:
            self._sent_t = status["t_s"]
            try:
                self._link.send(server.pack("status", s=status))
            except OSError:
                pass    # the server is behind (the next one supersedes it) or gone

    def close(self) -> None:
        if self._link is not None:
            self._stop()
        if self.out is not None:
            (self.out / CONSOLE_FILE).write_text(json.dumps({"pages": self.pages, "redraw": self.redraws}) + "\n")

    def _stop(self) -> None:
        """Tell the server to close its pages and exit; wait for it (CLOSE_S), else kill it."""
        try:
            self._link.setblocking(True)
            self._link.send(server.pack("close"))
        except OSError:
            pass
        if self._process is not None:
            try:
                self._process.wait(CLOSE_S)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
        self._link.close()
        self._link = None


def open_source(arg: str, sc, out_dir: Path, serving: Serving = Serving()) -> ConsoleSource:
    """The source of `console` (a free port) or `console:PORT` for the run's Scenario sc, listening
    where serving says; its URL goes to out_dir/URL_FILE once it serves."""
    try:
        port = int(arg) if arg else 0
    except ValueError:
        raise OperatorError(f"console:{arg}: the port must be a number") from None
    if not 0 <= port < 65536:
        raise OperatorError(f"console:{arg}: the port must be in 0..65535")
    check_bind(serving.bind, "console", secured=serving.cert is not None)
    source = ConsoleSource(port, sc, Path(out_dir), serving)
    source.serve()
    return source


def check_bind(addr: str, source: str, secured: bool) -> bool:
    """Whether addr, where the console is to listen, is reachable from other machines (not
    loopback). OperatorError naming --console-bind if addr is not an IP address, if the run's
    operator source is not the console, or if the run is not secured and addr is not loopback (a
    console others can reach serves TLS with the run's certificates)."""
    try:
        ip = ipaddress.ip_address(addr)
    except ValueError:
        raise OperatorError(f"--console-bind {addr}: not an IP address of this machine (e.g. 0.0.0.0 or "
                            "192.168.1.20)") from None
    if source.partition(":")[0] != "console" and addr != "127.0.0.1":
        raise OperatorError(f"--console-bind {addr}: the run's operator source is '{source}', not the console")
    if ip.is_loopback:
        return False
    if not secured:
        raise OperatorError(f"--console-bind {addr}: a console other machines can reach serves TLS with the run's "
                            "certificates: not with --insecure")
    return True
