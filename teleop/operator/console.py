"""The web console: a page in the operator's browser that drives the leader (`--operator console`
or `console:PORT`), served by aiohttp from the leader's process on a thread of its own.

    GET /?token=T          the page (teleop/operator/page/: plain HTML, CSS and JS, no CDN)
    GET /page/NAME?token=T its script and style sheet
    GET /ws?token=T        the WebSocket: the page's input in, the leader's status out (30 Hz)

Security: the server binds 127.0.0.1 only; every request carries the run's token (a random
URL-safe string, compared in constant time) or gets 403; the WebSocket upgrade also checks that
Origin is this server's own, so another site's page in the same browser cannot drive. The first
page to connect controls; every other page is a viewer (it sees the status, its input is
ignored) until the controlling page has gone, when the next page to connect controls.

The role message, at connect, also carries the course the page draws (teleop/operator/course.py:
gates, obstacles, goal; null without [task]); each status its contact and timer ("course").

The page sends, at each of its frames and at each input event, {"axes": [x, y], "buttons": [...],
"enable": bool, "t_ms": its clock (epoch ms)}; the server stamps it on the leader's clock on
arrival (the safety rules' timeout counts from there) and keeps only the newest for the tick
(one reference swapped under the GIL: the tick takes no lock and never waits for the server).
A closed socket and a hidden page (which sends a release, then nothing) are hands off within the
input timeout.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import math
import secrets
import threading
import time
from pathlib import Path
from typing import Callable

from teleop.operator import OperatorError
from teleop.operator.course import geometry
from teleop.operator.safety import Sample

PAGE = Path(__file__).with_name("page")
FILES = {"console.js": "application/javascript", "course.js": "application/javascript", "console.css": "text/css"}
STATUS_HZ = 30.0
MAX_MESSAGE = 4096        # bytes: an input message is ~100
# A socket whose page answers no ping for half of this is closed, freeing the controlling seat
# (its hands came off by the input timeout long before): long enough for a loaded machine.
HEARTBEAT_S = 5.0


class ConsoleSource:
    """The console as a LiveSource (teleop/operator/sources.py)."""

    def __init__(self, port: int, tau_max: float, enable_button: int, out: Path | None = None,
                 course: dict | None = None):
        """course: what the page draws of the scenario's [task] (teleop/operator/course.py), or None."""
        self.host, self.port, self.tau_max, self.out = "127.0.0.1", port, tau_max, out
        self.course = course
        self.enable_button = enable_button
        self.token = secrets.token_urlsafe(24)
        self.newest: Sample | None = None
        self.status: dict | None = None         # the leader's newest (LiveOperator.tick), none before its first tick
        self.latency_ms: float = float("nan")   # the newest input's page clock to its arrival
        self.controller = None                  # the controlling WebSocket
        self.clients: set = set()
        self.clock: Callable[[], float] | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}/?token={self.token}"

    def serve(self) -> None:
        """Start serving (before the run's clock starts: importing aiohttp and binding take a
        moment the ticks must not wait for) and leave the URL in out/console.url."""
        self._thread = threading.Thread(target=self._serve, name="operator-console", daemon=True)
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            raise OperatorError(f"console: cannot serve on {self.host}:{self.port} ({self._error})")
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "console.url").write_text(self.url + "\n")

    # The LiveSource protocol: called by the leader's loop.
    def start(self, clock: Callable[[], float]) -> None:
        self.clock = clock   # input before this (the run not started) is not taken

    def poll(self) -> Sample | None:
        sample, self.newest = self.newest, None
        return sample

    def show(self, status: dict) -> None:
        self.status = status

    def close(self) -> None:
        if self._loop is not None and self._thread is not None:
            asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop).result(10.0)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(10.0)

    # The server, on its own thread and event loop.
    def _serve(self) -> None:
        from aiohttp import web   # here: the one module that speaks aiohttp, loaded for a console only

        self._loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self._loop)
        app = web.Application(middlewares=[self._require_token], client_max_size=MAX_MESSAGE)
        app.router.add_get("/", self._index)
        app.router.add_get("/page/{name}", self._file)
        app.router.add_get("/ws", self._socket)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
        try:
            self._loop.run_until_complete(self._runner.setup())
            site = web.TCPSite(self._runner, self.host, self.port)
            self._loop.run_until_complete(site.start())
            self.port = self._runner.addresses[0][1]
        except OSError as exc:
            self._error = exc.strerror or exc
            self._ready.set()
            return
        self._broadcaster = self._loop.create_task(self._broadcast())
        self._ready.set()
        self._loop.run_forever()
        self._loop.close()

    async def _shutdown(self) -> None:
        self._broadcaster.cancel()
        for ws in list(self.clients):
            await ws.close()
        await self._runner.cleanup()

    def _token_ok(self, request) -> bool:
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    @property
    def _origins(self) -> set[str]:
        return {f"http://{self.host}:{self.port}", f"http://localhost:{self.port}"}

    @property
    def _require_token(self):
        """The middleware that answers 403 to any request without the token."""
        from aiohttp import web

        @web.middleware
        async def require_token(request, handler):
            if not self._token_ok(request):
                raise web.HTTPForbidden(text="a valid token is needed (the URL the launch printed)")
            return await handler(request)

        return require_token

    async def _index(self, request):
        from aiohttp import web

        html = (PAGE / "index.html").read_text().replace("{{TOKEN}}", self.token)
        return web.Response(text=html, content_type="text/html",
                            headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer",
                                     "Content-Security-Policy": "default-src 'self'; img-src data:; connect-src "
                                     + " ".join(o.replace("http", "ws") for o in sorted(self._origins))})

    async def _file(self, request):
        from aiohttp import web

        name = request.match_info["name"]
        if name not in FILES:
            raise web.HTTPNotFound()
        return web.Response(body=(PAGE / name).read_bytes(), content_type=FILES[name])

    async def _socket(self, request):
        from aiohttp import WSMsgType, web

        if request.headers.get("Origin") not in self._origins:
            raise web.HTTPForbidden(text="foreign origin")
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=HEARTBEAT_S)
        await ws.prepare(request)
        self.clients.add(ws)
        if self.controller is None:
            self.controller = ws
        await ws.send_str(json.dumps({"kind": "role", "role": "control" if ws is self.controller else "viewer",
                                      "tau_max": self.tau_max, "course": self.course}))
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT and ws is self.controller:
                    self._take(msg.data)
        finally:
            self.clients.discard(ws)
            if ws is self.controller:
                self.controller = None   # its hands come off by the input timeout
        return ws

    def _take(self, text: str) -> None:
        """A page's input message into the newest sample; a malformed one is ignored."""
        try:
            m = json.loads(text)
            axes = tuple(max(-1.0, min(1.0, float(a))) for a in m["axes"][:8])
            buttons = tuple(bool(b) for b in m.get("buttons", [])[:32])
            enable = bool(m["enable"])
            t_ms = float(m.get("t_ms", "nan"))
        except (ValueError, KeyError, TypeError):
            return
        clock = self.clock
        if clock is None:
            return
        self.latency_ms = time.time() * 1e3 - t_ms
        self.newest = Sample(clock(), axes, buttons, enable)

    async def _broadcast(self) -> None:
        while True:
            await asyncio.sleep(1.0 / STATUS_HZ)
            status, latency = self.status, self.latency_ms
            if self.clients and status is not None:
                text = json.dumps({"kind": "status", **status, "latency_ms": latency if math.isfinite(latency) else None})
                for ws in list(self.clients):
                    if not ws.closed:
                        await ws.send_str(text)


def open_source(arg: str, sc, out_dir: Path) -> ConsoleSource:
    """The source of `console` (a free port) or `console:PORT` for the run's Scenario sc; its URL
    goes to out_dir/console.url once it serves."""
    try:
        port = int(arg) if arg else 0
    except ValueError:
        raise OperatorError(f"console:{arg}: the port must be a number") from None
    if not 0 <= port < 65536:
        raise OperatorError(f"console:{arg}: the port must be in 0..65535")
    source = ConsoleSource(port, sc.operator.tau_max_Nm, sc.operator_mapping().enable_button, Path(out_dir),
                           geometry(sc.task))
    source.serve()
    return source
