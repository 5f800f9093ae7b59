"""The web console: a page in the operator's browser that drives the leader (`--operator console`
or `console:PORT`), served by aiohttp from the leader's process on a thread of its own.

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
timeout drops it instead of applying it late (teleop/operator/safety.py). The newest input is
handed to the tick by one reference swapped under the GIL: the tick takes no lock and never waits
for the server. A closed socket and a hidden page (which sends a release, then nothing) are hands
off within the input timeout.

The role message, at connect, carries what the page needs to read its keys and stick, and the
course it draws (teleop/operator/course.py: gates, obstacles, goal; null without [task]).

The status each page gets is the leader's (teleop/operator/live.py), with the follower's own
report (its true pose) only for a page that asked for the ghost, and for the controlling page the
gamepad's rumble when one is due (teleop/operator/feedback.py). At close the console leaves
CONSOLE_FILE beside the stream: the pages it served and the redraw rates they reported.
"""

from __future__ import annotations

import asyncio
import ipaddress
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable

from teleop.operator import OperatorError
from teleop.operator.course import geometry
from teleop.operator.feedback import Rumble, touching
from teleop.operator.loopback import LoopbackServer, Serving
from teleop.operator.safety import Sample

PAGE = Path(__file__).with_name("page")
FILES = {"console.js": "application/javascript", "keys.js": "application/javascript",
         "view.js": "application/javascript", "course.js": "application/javascript", "console.css": "text/css"}
STATUS_HZ = 30.0
MAX_MESSAGE = 4096        # bytes: an input message is ~100
# A socket whose page answers no ping for half of this is closed, freeing the controlling seat
# (its hands came off by the input timeout long before): long enough for a loaded machine.
HEARTBEAT_S = 5.0
SWITCH_S = 0.0005          # s: the GIL switch interval while a run has a console (start), Python's 0.005 otherwise
URL_FILE, CONSOLE_FILE = "console.url", "console.json"


class ConsoleSource:
    """The console as a LiveSource (teleop/operator/sources.py), for the run's Scenario sc."""

    def __init__(self, port: int, sc, out: Path | None = None, serving: Serving = Serving()):
        m = sc.operator_mapping()
        self.server = LoopbackServer("console", port, MAX_MESSAGE, serving)
        self.out = out
        self.tau_max = sc.operator.tau_max_Nm
        # What the page needs to turn its keys and stick into the device's axes (mapping.py).
        self.setup = {"tau_max": self.tau_max, "enable_button": m.enable_button, "keys": m.keys.as_dict(),
                      "layout": {c: [getattr(m, c).axis, getattr(m, c).invert] for c in ("drive", "turn")},
                      "course": geometry(sc.task)}
        self.newest: Sample | None = None
        self.status: dict | None = None         # the leader's newest (LiveOperator.tick), none before its first tick
        self.lag_floor_ms = math.inf            # the least arrival − t_ms of the controlling page's inputs
        self.controller = None                  # the controlling WebSocket
        self.clients: set = set()
        self.ghosts: set = set()                # the pages that asked for the follower's report
        self.redraws: list[dict] = []           # every page's redraw reports: {"t_s", "hz", "role"}
        self.pages = 0
        self.rumble = Rumble(self.tau_max)
        self.clock: Callable[[], float] | None = None
        self._broadcaster = None
        self._switch: float | None = None       # the switch interval before start (restored at close)

    @property
    def url(self) -> str:
        return self.server.url

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def token(self) -> str:
        return self.server.token

    def serve(self) -> None:
        """Start serving (before the run's clock starts: importing aiohttp and binding take a
        moment the ticks must not wait for) and leave the URL in out/URL_FILE."""
        self.server.serve(self._routes, self._started)
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / URL_FILE).write_text(self.url + "\n")

    # The LiveSource protocol: called by the leader's loop.
    def start(self, clock: Callable[[], float]) -> None:
        self.clock = clock   # input before this (the run not started) is not taken
        # The server's thread shares the GIL with the leader's loop, which lets it go at every
        # Zenoh put: at Python's default switch interval (5 ms) the thread could keep it that
        # long each time and the loop fell behind real time. SWITCH_S bounds the wait.
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(SWITCH_S)

    def poll(self) -> Sample | None:
        sample, self.newest = self.newest, None
        return sample

    def show(self, status: dict) -> None:
        self.status = status

    def close(self) -> None:
        if self._switch is not None:
            sys.setswitchinterval(self._switch)
        self.server.close(self._shutdown)
        if self.out is not None:
            (self.out / CONSOLE_FILE).write_text(json.dumps({"pages": self.pages, "redraw": self.redraws}) + "\n")

    # The server, on its own thread and event loop (teleop/operator/loopback.py).
    def _routes(self, app) -> None:
        self.server.add_page(app, PAGE, FILES, self._policy)
        app.router.add_get("/ws", self._socket)

    def _started(self) -> None:
        self._broadcaster = self.server.loop.create_task(self._broadcast())

    async def _shutdown(self) -> None:
        self._broadcaster.cancel()
        for ws in list(self.clients):
            await ws.close()

    def _policy(self, request) -> str:
        ws = self.server.origin(request).replace("http", "ws", 1)
        return f"default-src 'self'; img-src data:; connect-src {ws}"

    async def _socket(self, request):
        from aiohttp import WSMsgType, web

        if not self.server.origin_ok(request):
            raise web.HTTPForbidden(text="foreign origin")
        # No permessage-deflate: the messages are small, and compressing them costs the server's
        # thread CPU under the GIL the leader's loop waits for.
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=HEARTBEAT_S, compress=False)
        await ws.prepare(request)
        self.clients.add(ws)
        self.pages += 1
        if self.controller is None:
            self.controller, self.lag_floor_ms = ws, math.inf
        role = "control" if ws is self.controller else "viewer"
        await ws.send_str(json.dumps({"kind": "role", "role": role, **self.setup}))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    self._take(ws, msg.data)
        finally:
            self.clients.discard(ws)
            self.ghosts.discard(ws)
            if ws is self.controller:
                self.controller = None   # its hands come off by the input timeout
        return ws

    def _take(self, ws, text: str) -> None:
        """A page's message; a malformed one, or a viewer's input, is ignored."""
        arrived_ms = time.time() * 1e3
        try:
            m = json.loads(text)
            kind = m["kind"]
            if kind == "ghost":
                (self.ghosts.add if m["on"] is True else self.ghosts.discard)(ws)
            elif kind == "redraw" and self.clock is not None:
                self.redraws.append({"t_s": self.clock(), "hz": float(m["hz"]),
                                     "role": "control" if ws is self.controller else "viewer"})
            elif kind == "input" and ws is self.controller and self.clock is not None:
                axes = tuple(max(-1.0, min(1.0, float(a))) for a in m["axes"][:8])
                buttons = tuple(bool(b) for b in m.get("buttons", [])[:32])
                enable, t_ms = bool(m["enable"]), float(m["t_ms"])
                if not math.isfinite(t_ms):
                    return
                lag = arrived_ms - t_ms
                self.lag_floor_ms = min(self.lag_floor_ms, lag)
                queued_s = (lag - self.lag_floor_ms) * 1e-3
                self.newest = Sample(self.clock() - queued_s, axes, buttons, enable, t_ms)
        except (ValueError, KeyError, TypeError, AttributeError):
            return

    async def _broadcast(self) -> None:
        while True:
            await asyncio.sleep(1.0 / STATUS_HZ)
            status = self.status
            if not self.clients or status is None:
                continue
            shown = dict(status)
            follower = shown.pop("follower") or {}
            shown["d2"] = follower.get("d2")
            truth = {k: follower.get(k) for k in ("pose", "v", "link")} if follower else None
            effect = self.rumble.step(status["t_s"], status["link"], status["tau_h"], touching(status))
            for ws in list(self.clients):
                if ws.closed:
                    continue
                message = {"kind": "status", **shown, "truth": truth if ws in self.ghosts else None}
                if ws is self.controller and effect is not None:
                    message["rumble"] = effect
                await ws.send_str(json.dumps(_finite(message)))


def _finite(value):
    """value with every non-finite float as None: JSON has no NaN (the page's parser refuses it)."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_finite(v) for v in value]
    return value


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
