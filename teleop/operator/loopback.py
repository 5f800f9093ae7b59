"""A page server for the person in front of the browser: aiohttp on 127.0.0.1 (or on the address
a `Serving` names, over TLS), on a thread and event loop of its own, every request checked for a
token (the one module that sets up aiohttp's server; the operator's console,
teleop/operator/console.py, and a trial's ready page, teleop/trials/ready.py, serve through it).

Security: it binds 127.0.0.1 unless its Serving names another address, which it serves over TLS
with the Serving's certificate (the caller checks that such an address is allowed:
console.check_bind); every request carries the server's token (a random URL-safe string, compared
in constant time) or gets 403 before any handler sees it; `origin_ok` tells whether a request
comes from a page of this server (its Origin the scheme served and the Host the browser asked
for: a WebSocket upgrade, a POST), so that another site's page in the same browser cannot act
through it.
"""

from __future__ import annotations

import asyncio
import hmac
import ipaddress
import secrets
import socket
import ssl
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from teleop.operator import OperatorError


@dataclass(frozen=True)
class Serving:
    """Where a source that serves a page (the console) listens: bind, an IP address of this
    machine; cert and key, PEM files to serve TLS with (None: plain HTTP, for loopback only)."""

    bind: str = "127.0.0.1"
    cert: Path | None = None
    key: Path | None = None


class LoopbackServer:
    """serve(routes) starts it: routes(app) adds the handlers to the aiohttp Application."""

    def __init__(self, name: str, port: int, max_body: int, serving: Serving = Serving()):
        """name: what it is, for its errors ("console"); port: 0 for a free one; max_body: bytes."""
        self.name, self.host, self.port, self.max_body = name, serving.bind, port, max_body
        self.serving = serving
        self.token = secrets.token_urlsafe(24)
        self.loop: asyncio.AbstractEventLoop | None = None
        self._runner = None
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None

    @property
    def tls(self) -> bool:
        return self.serving.cert is not None

    @property
    def url(self) -> str:
        host = socket.getfqdn() if ipaddress.ip_address(self.host).is_unspecified else self.host
        host = f"[{host}]" if ":" in host else host
        return f"{'https' if self.tls else 'http'}://{host}:{self.port}/?token={self.token}"

    def origin(self, request) -> str:
        """The origin of this server's pages as the browser asked for it: the scheme served, the Host."""
        return f"{'https' if self.tls else 'http'}://{request.host}"

    def origin_ok(self, request) -> bool:
        return request.headers.get("Origin") == self.origin(request)

    def add_page(self, app, page: Path, files: dict[str, str], policy: Callable[[object], str]) -> None:
        """GET / (page/index.html, its {{TOKEN}} the token; policy(request): its
        Content-Security-Policy) and GET /page/NAME (files: the other files of page/ served, name ->
        content type)."""
        from aiohttp import web

        async def index(request):
            html = (page / "index.html").read_text().replace("{{TOKEN}}", self.token)
            return web.Response(text=html, content_type="text/html",
                                headers={"Cache-Control": "no-store", "Referrer-Policy": "no-referrer",
                                         "Content-Security-Policy": policy(request)})

        async def file(request):
            name = request.match_info["name"]
            if name not in files:
                raise web.HTTPNotFound()
            return web.Response(body=(page / name).read_bytes(), content_type=files[name],
                                headers={"Cache-Control": "no-store"})

        app.router.add_get("/", index)
        app.router.add_get("/page/{name}", file)

    def serve(self, routes: Callable, started: Callable[[], None] | None = None) -> None:
        """Bind and serve; started() runs on the server's loop once it listens (a task to create).
        A port it cannot bind, or a certificate it cannot load, is an OperatorError naming it."""
        self._thread = threading.Thread(target=self._serve, args=(routes, started), name=self.name, daemon=True)
        self._thread.start()
        self._ready.wait(30.0)
        if self._error is not None:
            raise OperatorError(f"{self.name}: cannot serve on {self.host}:{self.port} ({self._error})")

    def close(self, shutdown: Callable | None = None) -> None:
        """Stop serving, after the coroutine function shutdown() (its sockets to close) if given."""
        if self.loop is None or self._thread is None:
            return

        async def stop():
            if shutdown is not None:
                await shutdown()
            await self._runner.cleanup()

        asyncio.run_coroutine_threadsafe(stop(), self.loop).result(10.0)
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(10.0)

    def _serve(self, routes: Callable, started: Callable[[], None] | None) -> None:
        from aiohttp import web   # here: loaded for a page server only

        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)
        app = web.Application(middlewares=[self._require_token(web)], client_max_size=self.max_body)
        routes(app)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False, shutdown_timeout=1.0)
        try:
            context = None
            if self.tls:
                context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
                context.load_cert_chain(self.serving.cert, self.serving.key)
            self.loop.run_until_complete(self._runner.setup())
            site = web.TCPSite(self._runner, self.host, self.port, ssl_context=context)
            self.loop.run_until_complete(site.start())
            self.port = self._runner.addresses[0][1]
        except (OSError, ssl.SSLError) as exc:
            self._error = getattr(exc, "strerror", None) or exc
            self._ready.set()
            return
        if started is not None:
            started()
        self._ready.set()
        self.loop.run_forever()
        self.loop.close()

    def token_ok(self, request) -> bool:
        given = request.query.get("token", "")
        return hmac.compare_digest(given.encode(), self.token.encode())

    def _require_token(self, web):
        """The middleware that answers 403 to any request without the token."""

        @web.middleware
        async def require_token(request, handler):
            if not self.token_ok(request):
                raise web.HTTPForbidden(text="a valid token is needed (the URL the program printed)")
            return await handler(request)

        return require_token
