"""The console's page server, a process of its own beside the leader's (`python -m
teleop.operator.console_server FD`, started by teleop/operator/console.py): aiohttp serving the
page and its WebSockets, the JSON of every message, the gamepad's rumble pattern. The leader's
loop shares no interpreter with it, so no GIL: its tick only reads and writes a socket.

The link to the leader is FD, one end of an unnamed AF_UNIX socket pair (SOCK_SEQPACKET: whole
messages, in order; no address, so no other process can reach it), carrying JSON objects by "k"
(NaN kept: both ends are Python):

    leader -> server
      setup   {port, bind, cert, key, page: what the page needs (keys, layout, course, tau_max)}
      status  {s: the leader's newest status (teleop/operator/live.py)}, at about 2 x STATUS_HZ
      close   {}: close every page, stop serving, answer "closed", exit
    server -> leader
      ready   {url, port, token} once it listens, or error {why} (it exits)
      input   {axes, buttons, enable, t_ms, queued_s, mono_ns}: the controlling page's input, as
              read (queued_s: how long it waited on the way beyond the least of this page's
              inputs; mono_ns: its arrival, CLOCK_MONOTONIC, the leader stamping it from that)
      redraw  {hz, role, mono_ns}: a page's redraws in its last second
      page    {}: a page connected
      closed  {}

A message the socket cannot take at once is dropped (the newest input or status supersedes it).
The leader's end closing (its process gone) closes the server too.

The page's messages, the token, the Origin check and the one controlling page: console.py.
"""

import argparse
import asyncio
import json
import math
import socket
import sys
import threading
import time

from pathlib import Path

from teleop.operator import OperatorError
from teleop.operator.feedback import Rumble, touching
from teleop.operator.loopback import LoopbackServer, Serving

PAGE = Path(__file__).with_name("page")
FILES = {"console.js": "application/javascript", "keys.js": "application/javascript",
         "view.js": "application/javascript", "course.js": "application/javascript", "console.css": "text/css"}
STATUS_HZ = 30.0          # the pages' status
MAX_MESSAGE = 4096        # bytes: a page's input message is ~100
# A socket whose page answers no ping for half of this is closed, freeing the controlling seat
# (its hands came off by the input timeout long before): long enough for a loaded machine.
HEARTBEAT_S = 5.0
MAX_LINK_MESSAGE = 65536  # bytes: a status with a course is ~1 KB, the setup a few KB


def pack(kind: str, **fields) -> bytes:
    return json.dumps({"k": kind, **fields}, default=_plain).encode()


def _plain(value):
    """A numpy scalar as its Python value (a status may hold one)."""
    item = getattr(value, "item", None)
    if item is None:
        raise TypeError(f"cannot send a {type(value).__name__}")
    return item()


def unpack(data: bytes) -> dict:
    return json.loads(data)


class PageServer:
    """The console's server: its pages, the leader's newest status, and the link to the leader."""

    def __init__(self, link: socket.socket, setup: dict):
        self.link = link
        self.page = setup["page"]
        serving = Serving(setup["bind"], setup["cert"], setup["key"])
        self.server = LoopbackServer("console", setup["port"], MAX_MESSAGE, serving)
        self.status: dict | None = None
        self.lag_floor_ms = math.inf            # the least arrival − t_ms of the controlling page's inputs
        self.controller = None                  # the controlling WebSocket
        self.clients: set = set()
        self.ghosts: set = set()                # the pages that asked for the follower's report
        self.rumble = Rumble(self.page["tau_max"])
        self.done = threading.Event()
        self._broadcaster = None

    def send(self, kind: str, **fields) -> None:
        try:
            self.link.send(pack(kind, **fields), socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            pass   # superseded by the next one
        except OSError:
            self.done.set()   # the leader is gone

    def serve(self) -> None:
        self.server.serve(self._routes, self._started)

    def close(self) -> None:
        self.server.close(self._shutdown)

    # On the server's event loop (teleop/operator/loopback.py).
    def _routes(self, app) -> None:
        self.server.add_page(app, PAGE, FILES, self._policy)
        app.router.add_get("/ws", self._socket)

    def _started(self) -> None:
        self._broadcaster = self.server.loop.create_task(self._broadcast())
        self.server.loop.add_reader(self.link.fileno(), self._from_leader)

    def _from_leader(self) -> None:
        try:
            data = self.link.recv(MAX_LINK_MESSAGE, socket.MSG_DONTWAIT)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            data = b""
        if not data:   # the leader's end closed: its process is gone
            self.server.loop.remove_reader(self.link.fileno())
            self.done.set()
            return
        m = unpack(data)
        if m["k"] == "status":
            self.status = m["s"]
        elif m["k"] == "close":
            self.server.loop.remove_reader(self.link.fileno())
            self.done.set()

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
        # No permessage-deflate: the messages are small.
        ws = web.WebSocketResponse(max_msg_size=MAX_MESSAGE, heartbeat=HEARTBEAT_S, compress=False)
        await ws.prepare(request)
        self.clients.add(ws)
        self.send("page")
        if self.controller is None:
            self.controller, self.lag_floor_ms = ws, math.inf
        role = "control" if ws is self.controller else "viewer"
        await ws.send_str(json.dumps({"kind": "role", "role": role, **self.page}))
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
        mono_ns, arrived_ms = time.monotonic_ns(), time.time() * 1e3
        try:
            m = json.loads(text)
            kind = m["kind"]
            if kind == "ghost":
                (self.ghosts.add if m["on"] is True else self.ghosts.discard)(ws)
            elif kind == "redraw":
                self.send("redraw", hz=float(m["hz"]), role="control" if ws is self.controller else "viewer",
                          mono_ns=mono_ns)
            elif kind == "input" and ws is self.controller:
                axes = [max(-1.0, min(1.0, float(a))) for a in m["axes"][:8]]
                buttons = [bool(b) for b in m.get("buttons", [])[:32]]
                enable, t_ms = bool(m["enable"]), float(m["t_ms"])
                if not math.isfinite(t_ms):
                    return
                lag = arrived_ms - t_ms
                self.lag_floor_ms = min(self.lag_floor_ms, lag)
                self.send("input", axes=axes, buttons=buttons, enable=enable, t_ms=t_ms,
                          queued_s=(lag - self.lag_floor_ms) * 1e-3, mono_ns=mono_ns)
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.operator.console_server",
                                description="The console's page server (started by the leader site).")
    p.add_argument("fd", type=int, help="the leader's end of the socket pair")
    a = p.parse_args(argv)
    link = socket.socket(fileno=a.fd)
    m = unpack(link.recv(MAX_LINK_MESSAGE))
    server = PageServer(link, m)
    try:
        server.serve()
    except OperatorError as exc:
        link.send(pack("error", why=str(exc)))
        return 1
    link.send(pack("ready", url=server.server.url, port=server.server.port, token=server.server.token))
    server.done.wait()
    server.close()
    try:
        link.send(pack("closed"))
    except OSError:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
