"""The Rerun web viewer in a real browser (tests only): `rerun --serve-web` serves the viewer, which
fetches the recording over HTTP from a file server of the test's,
Debian's Chromium (headless, software WebGL: SwiftShader) shows it, driven by Playwright, and the
viewer is asked what it shows through its Viewer Control API (`WebHandle.viewer_control`, the page's
`window._handle`).

The API speaks protobuf (`rerun/v1alpha1/viewer_control.proto` of the pinned rerun-sdk, 0.41.0).
The few messages used here are read and written by hand (`_fields`, `_message`) with their field
numbers from that file, so the tests need no protobuf package:

    ViewerControlRequest / ViewerControlResponse   3 get_state, 5 save_screenshot, 12 get_blueprint
    GetStateResponse      3 recordings (ViewerRecording), 5 views (ViewerView), 7 loading
    ViewerRecording       1 store_id, 2 timelines (ViewerTimeline)
    ViewerTimeline        1 timeline (common Timeline: 1 name), 3 time_range (common TimeRange:
                          1 start, 2 end, int64 ns)
    ViewerView            1 view_id, 2 class, 3 name, 5 visible, 6 reports (ViewerReport: 2 summary)
    ViewerLoadingSource   1 name, 2 status
    SaveScreenshotResponse 1 png;  GetBlueprintResponse 2 json
"""

import base64
import functools
import http.server
import json
import subprocess
import threading
import urllib.parse
from contextlib import contextmanager
from pathlib import Path

import waits

from teleop.apps.launch import free_port
from teleop.recording import rerun_cli

CHROMIUM = "/usr/bin/chromium"
# Software WebGL: no GPU here. Without these Chromium offers the viewer no adapter at all.
CHROMIUM_ARGS = ["--enable-unsafe-swiftshader", "--use-angle=swiftshader", "--ignore-gpu-blocklist"]
# One viewer call (a paint for a screenshot) on two loaded cores with a software rasterizer.
CALL_TIMEOUT_MS = 120_000


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[i]
        value |= (b & 0x7F) << shift
        i, shift = i + 1, shift + 7
        if b < 0x80:
            return value, i


def _fields(buf: bytes) -> dict[int, list]:
    """A protobuf message as {field number: [values]}: ints for varints, bytes for the rest."""
    out: dict[int, list] = {}
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 2:
            n, i = _varint(buf, i)
            value, i = buf[i:i + n], i + n
        elif wire in (1, 5):
            n = 8 if wire == 1 else 4
            value, i = buf[i:i + n], i + n
        else:
            raise ValueError(f"protobuf wire type {wire} in a viewer answer")
        out.setdefault(number, []).append(value)
    return out


def _message(number: int, body: bytes = b"") -> bytes:
    """A message holding one field `number` of length-delimited body (body < 128 bytes)."""
    assert len(body) < 128
    return bytes([number << 3 | 2, len(body)]) + body


def _text(fields: dict, number: int, default: str = "") -> str:
    return fields[number][0].decode() if number in fields else default


def _int64(value: int) -> int:
    return value - (1 << 64) if value >= 1 << 63 else value


class Viewer:
    """The page of a web viewer showing one recording."""

    def __init__(self, page):
        self.page = page

    def _call(self, request: bytes) -> dict[int, list]:
        """One Viewer Control call: the response's fields (ViewerControlResponse's one field)."""
        # Playwright's evaluate has no timeout of its own: a call the viewer never answers (seen
        # while its server spun a core) would hang the test. The page's timer bounds it.
        answer = self.page.evaluate(
            """async ([bytes, ms]) => {
                const late = new Promise((resolve) => setTimeout(() => resolve(null), ms));
                const out = await Promise.race([window._handle.viewer_control(new Uint8Array(bytes)), late]);
                if (out === null) return null;
                let s = ""; for (const b of out) s += String.fromCharCode(b);
                return btoa(s);
            }""", [list(request), CALL_TIMEOUT_MS])
        if answer is None:
            raise AssertionError(f"the web viewer did not answer a call within {CALL_TIMEOUT_MS / 1000:g} s")
        response = _fields(base64.b64decode(answer))
        (body,), = response.values()
        return _fields(body)

    def started(self) -> bool:
        return self.page.evaluate("() => window._handle !== undefined")

    def state(self) -> dict:
        """What the viewer shows: {"loading": [status], "timelines": {name: (start_ns, end_ns)}
        of the active recording, "views": [(class, name, visible, [report summaries])]}."""
        state = self._call(_message(3))
        timelines = {}
        for rec in state.get(3, []):
            for tl in _fields(rec).get(2, []):
                tl = _fields(tl)
                name = _text(_fields(tl[1][0]), 1)
                if 3 in tl:
                    r = _fields(tl[3][0])
                    timelines[name] = (_int64(r.get(1, [0])[0]), _int64(r.get(2, [0])[0]))
        views = []
        for v in state.get(5, []):
            v = _fields(v)
            views.append((_text(v, 2), _text(v, 3), bool(v.get(5, [0])[0]),
                          [_text(_fields(r), 2) for r in v.get(6, [])]))
        return {"loading": [_text(_fields(s), 2) for s in state.get(7, [])], "timelines": timelines, "views": views}

    def blueprint(self) -> dict:
        """The blueprint the viewer uses for the active recording, as the viewer's JSON."""
        return json.loads(_text(self._call(_message(12)), 2))

    def screenshot(self, path: Path) -> None:
        """The whole viewer as the viewer paints it (it answers after painting the next frame)."""
        path.write_bytes(self._call(_message(5))[1][0])


class _FileServer(http.server.ThreadingHTTPServer):
    daemon_threads = True


class _Cors(http.server.SimpleHTTPRequestHandler):
    """The recording's directory, readable by the viewer's page (another port: another origin)."""

    def end_headers(self):
        self.send_header("Access-Control-Allow-Origin", "*")
        super().end_headers()

    def log_message(self, *args):
        pass


@contextmanager
def serving(rrd: Path, width: int = 1600, height: int = 1000):
    """A web viewer on rrd in headless Chromium, width × height: yields a Viewer once the viewer
    has started. (The page keeps its size: after a resize the viewer paints the layout at once
    and the plots' lines frames later, so a picture taken then shows empty plots.)"""
    from playwright.sync_api import sync_playwright

    web, grpc, files = free_port(), free_port(), free_port()
    # The viewer is served without a file and fetches the .rrd over HTTP itself (`?url=` of the
    # file): serving a file, rerun 0.41's server spins a core for as long as it runs (100 % CPU
    # from its start, with or without a viewer), which starved the browser's software drawing.
    server = subprocess.Popen([rerun_cli(), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web),
                               "--port", str(grpc)],
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    data = _FileServer(("127.0.0.1", files), functools.partial(_Cors, directory=str(rrd.parent)))
    threading.Thread(target=data.serve_forever, daemon=True).start()
    try:
        waits.wait_listening(web)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page(viewport={"width": width, "height": height})
                page.set_default_timeout(CALL_TIMEOUT_MS)
                page.goto(f"http://127.0.0.1:{web}/?hide_welcome_screen&persist=0"
                          f"&url={urllib.parse.quote(f'http://127.0.0.1:{files}/{rrd.name}', safe='')}")
                viewer = Viewer(page)
                waits.until(viewer.started, CALL_TIMEOUT_MS / 1000, "the web viewer starting", poll_s=0.5)
                yield viewer
            finally:
                browser.close()
    finally:
        data.shutdown()
        data.server_close()
        server.terminate()
        server.wait(timeout=10)
