"""The web console in a real browser (Debian's chromium, driven by Playwright): the keys (the
scenario's and the page's own), the stick and a gamepad drive; a release, a hidden page or a
closed socket lets go; an input that waited past the timeout is never applied; a safe stop shows
its banner and rumbles; the ghost reaches only the page that asks; the token, the Origin and the
one controlling page hold. The leader here is the console's LiveOperator ticked at 1 kHz by a
thread of the test, on a device state, a delivered velocity and a link the test sets. A real run
driven from the page: test_console_run.py."""

import asyncio
import base64
import http.client
import json
import math
import socket
import threading
import time
import urllib.error
import urllib.request
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest
from pages import shows

import waits
from teleop.config import scenario
from teleop.operator import OperatorError, console, stream
from teleop.operator.live import LiveOperator
from teleop.site.course import CourseView

ROOT = Path(__file__).resolve().parents[3]
# The input timeout of these tests: a browser on the shared two-core test host, loaded by the
# suite, misses its frames for longer than the product's 0.1 s now and then.
SC = scenario.load(ROOT / "scenarios" / "paper.toml", ["operator.timeout_s=0.3"])
TIMEOUT_S = SC.operator.timeout_s
FORWARD, LEFT = (1.0, 0.0), (0.0, math.pi / 2)   # q_d of full forward, of a full left turn


class Leader:
    """The console's operator ticked at 1 kHz: q_d lands in `rows`, as in the leader's loop."""

    def __init__(self, tmp: Path, sc=SC):
        self.rows = np.array([[-np.inf, np.inf, 0.0, 0.0]])
        self.source = console.open_source("", sc, tmp)
        self.op = LiveOperator(self.source, sc, self.rows, tmp / "operator.parquet",
                               CourseView(sc) if sc.task.active else None)   # as the leader site gives it
        self.x, self.remote, self.link = np.zeros(4), np.zeros(2), "ok"
        self.written = {name: [] for name in stream.SCHEMA.names}   # the stream's ticks, as handed over
        self.op.writer.sink = self._collect
        self.running = True
        t0 = time.monotonic()
        self.op.start(lambda: time.monotonic() - t0)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while self.running:
            self.op.tick(self.op.clock(), self.link == "safe_stop", self.link, self.x, self.remote, 0.05)
            time.sleep(0.001)

    @property
    def q_d(self):
        return tuple(self.rows[0, 2:])

    def _collect(self, block: dict, first: int) -> None:
        """The stream writer's sink: a block of ticks (stream.BLOCK), kept in order."""
        assert first == len(self.written["t_s"])
        for name in stream.SCHEMA.names:   # latency_ms last: kept() counts the ticks kept whole
            self.written[name].extend(block[name])

    def ticks(self) -> int:
        """The ticks run so far."""
        return self.op.writer.n

    def kept(self) -> int:
        """The ticks the writer has handed over (a block at a time)."""
        return len(self.written["latency_ms"])

    def engaged_since(self, n: int, more: int = 200) -> list[bool]:
        """Whether each tick from the n-th drove, once `more` ticks have run past it and been handed over."""
        waits.until(lambda: self.kept() >= n + more, 10.0, f"{more} ticks")
        return self.written["engaged"][n:n + more]

    def first_off(self, since_s: float) -> int:
        """The first tick at or after the leader's time since_s whose hands were off (waiting for
        the block that holds it)."""
        rows = self.written

        def find():
            n = self.kept()
            return next((k for k in range(n) if rows["t_s"][k] >= since_s and not rows["engaged"][k]), None)
        waits.until(lambda: find() is not None, 10.0, f"a tick without hands after {since_s:.3f} s")
        return find()

    @property
    def reason(self):
        return self.source.status and self.source.status["reason"]

    def close(self):
        self.running = False
        self.thread.join()
        self.op.close()


@pytest.fixture
def leader(tmp_path):
    lead = Leader(tmp_path)
    yield lead
    lead.close()


def _controls(page):
    page.wait_for_selector("text=You control the robot.")
    waits.until(lambda: page.is_visible("#keys-rows"), 5.0, "the keys drawn")


def test_hold_w_drives_forward_and_release_lets_go_at_once(open_page, leader):
    page = open_page(leader.source.url)
    _controls(page)
    waits.until(lambda: leader.reason == "released", 5.0, "the page's first input (nothing held)")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == FORWARD, 5.0, "W held: full forward")
    page.keyboard.down("ArrowLeft")
    waits.until(lambda: leader.q_d == (1.0, pytest.approx(math.pi / 2)), 5.0, "← too: a full left turn")
    page.keyboard.up("ArrowLeft")
    page.keyboard.up("KeyW")
    released = time.monotonic()
    waits.until(lambda: leader.q_d == (0.0, 0.0) and leader.reason == "released", 5.0, "W released")
    assert time.monotonic() - released < 0.5
    shows(page, "hands", "off")
    shows(page, "d1", "50 ms")   # the follower -> leader delay now (the Leader's 0.05 s)


def test_the_stick_dragged_forward_drives_and_let_go_stops(open_page, leader):
    page = open_page(leader.source.url)
    _controls(page)
    waits.until(lambda: leader.reason == "released", 5.0, "the page's first input (nothing held)")
    box = page.locator("#stick").bounding_box()
    cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(cx, cy)
    page.mouse.down()
    page.mouse.move(cx, box["y"] - 20, steps=5)   # past the top: the stick at its stop, forward
    waits.until(lambda: leader.q_d == (1.0, pytest.approx(0.0, abs=1e-9)), 5.0, "the stick pushed forward")
    page.mouse.up()
    waits.until(lambda: leader.q_d == (0.0, 0.0) and leader.reason == "released", 5.0, "the stick let go")


def test_the_scenario_s_keys_and_the_page_s_own_drive_and_the_page_s_persist(open_page, tmp_path):
    sc = scenario.load(ROOT / "scenarios" / "paper.toml",
                       ["operator.timeout_s=0.3", 'operator.keys=[["KeyI"], ["KeyK"], ["KeyJ"], ["KeyL"]]'])
    lead = Leader(tmp_path, sc)
    try:
        page = open_page(lead.source.url)
        _controls(page)
        shows(page, "keys-whose", "(the scenario's)")
        shows(page, "keys-forward", "I")
        waits.until(lambda: lead.reason == "released", 5.0, "the page's first input")
        n = lead.ticks()
        page.keyboard.down("KeyW")                         # not bound here: no enable, nothing moves
        assert not any(lead.engaged_since(n))
        page.keyboard.up("KeyW")
        page.keyboard.down("KeyJ")
        waits.until(lambda: lead.q_d == LEFT, 5.0, "J: the scenario's left")
        page.keyboard.up("KeyJ")
        # Rebound on the page, from the keyboard: the button focused, Enter, then the new key.
        page.focus("#rebind-forward")
        page.keyboard.press("Enter")
        shows(page, "keys-note", "press the key for forward")
        page.keyboard.press("KeyU")
        shows(page, "keys-forward", "U")
        shows(page, "keys-whose", "(this browser's)")
        page.reload()                                      # kept in this browser for the console's address
        _controls(page)
        shows(page, "keys-forward", "U")
        waits.until(lambda: lead.reason == "released", 5.0, "the reloaded page's first input")
        page.keyboard.down("KeyU")
        waits.until(lambda: lead.q_d == FORWARD, 5.0, "U: the page's forward")
        page.keyboard.up("KeyU")
        page.click("#keys-reset")
        shows(page, "keys-forward", "I")
        shows(page, "keys-whose", "(the scenario's)")
    finally:
        lead.close()


def test_a_hidden_page_and_a_closed_socket_take_the_hands_off_within_the_timeout(open_page, leader):
    """Read on the leader's clock from the operator stream: the hands come off within the timeout
    of the page hiding (its release, or the timeout of its last input if the release is slow) and,
    for a closed page, at its closing release (its blur) or else at the first tick past the
    timeout after its last input, however late the test's ticks run (a tick's gap from the one
    before it is the slack)."""
    page = open_page(leader.source.url)
    waits.until(lambda: leader.reason == "released", 10.0, "the page's first input")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == FORWARD, 5.0, "W held")
    hidden_ms = page.evaluate("Object.defineProperty(document, 'hidden', {value: true, configurable: true});"
                              "document.dispatchEvent(new Event('visibilitychange'));"
                              "performance.timeOrigin + performance.now()")
    hidden = hidden_ms * 1e-3 - (time.time() - leader.op.clock())   # the page's epoch ms on the leader's clock
    waits.until(lambda: leader.q_d == (0.0, 0.0), 5.0, "the page hidden")
    rows = leader.written
    off = leader.first_off(hidden)
    assert rows["t_s"][off] - hidden <= TIMEOUT_S + (rows["t_s"][off] - rows["t_s"][off - 1])
    page.evaluate("Object.defineProperty(document, 'hidden', {value: false, configurable: true})")
    page.keyboard.up("KeyW")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == FORWARD, 5.0, "visible again, W pressed anew")
    driving = leader.op.clock()
    page.close()   # W still held: the socket closes, the input stops
    closed = leader.op.clock()
    waits.until(lambda: leader.reason == "timeout", 5.0, "the socket closed")
    assert leader.q_d == (0.0, 0.0)
    off = leader.first_off(driving)
    newest = rows["input_t_s"][off]   # the page's last input, stamped with when it was read
    assert newest <= closed + 0.02
    if rows["reason"][off] == "released":
        # The closing page's blur sent its release first (console.js): that input took the hands
        # off when it came, and nothing came after it.
        assert not rows["engaged"][off] and rows["t_s"][off] - newest <= TIMEOUT_S
    else:   # the socket closed first: the timeout of its last input, at the first tick past it
        assert rows["reason"][off] == "timeout"
        assert rows["t_s"][off - 1] - newest <= TIMEOUT_S < rows["t_s"][off] - newest


def test_an_input_that_waited_longer_than_the_timeout_is_never_applied(leader):
    """A controlling client whose inputs are sent with their page time: fresh ones establish the
    transit; a press that waited 0.5 s on the way (a queued burst) is older than the timeout and
    moves nothing; a fresh press after a release drives."""
    from aiohttp import ClientSession

    async def client():
        origin = f"http://127.0.0.1:{leader.source.port}"
        async with ClientSession() as s, s.ws_connect(f"{origin}/ws?token={leader.source.token}",
                                                       origin=origin) as ws:
            assert json.loads((await ws.receive()).data)["role"] == "control"

            async def send(enable, age_s=0.0, n=20):
                for _ in range(n):
                    await ws.send_str(json.dumps({"kind": "input", "axes": [0.0, -1.0], "enable": enable,
                                                  "t_ms": time.time() * 1e3 - age_s * 1e3}))
                    await asyncio.sleep(0.005)

            await send(False)
            start = leader.ticks()
            await send(True, age_s=0.5, n=60)                # 0.3 s of a burst, each 0.5 s old
            late = await asyncio.to_thread(leader.engaged_since, start, 300)
            await send(False)
            await send(True)
            await asyncio.to_thread(waits.until, lambda: leader.q_d == FORWARD, 5.0, "a fresh press")
            return late

    with ThreadPoolExecutor(1) as pool:   # a loop of its own: Playwright's holds this thread's
        late = pool.submit(asyncio.run, client()).result()
    assert not any(late)
    assert leader.reason == "engaged"


PAD = """
window.__rumbles = [];
const pad = { id: "scripted pad", index: 0, connected: true, mapping: "standard", timestamp: 0,
  axes: [1.0, 0.0, 0.0, 0.0],
  buttons: Array.from({length: 17}, (_, i) => ({pressed: i === 5, touched: i === 5, value: i === 5 ? 1 : 0})),
  vibrationActuator: { type: "dual-rumble",
    playEffect: (kind, p) => { window.__rumbles.push([kind, p.strongMagnitude, p.weakMagnitude, p.duration]);
                               return Promise.resolve("complete"); } } };
navigator.getGamepads = () => [pad, null, null, null];
window.__pad = pad;
"""


def test_a_gamepad_turns_and_its_rumble_follows_the_arm_s_torque(open_page, leader):
    # The device held 0.5 rad short of the full right turn: |τ_h| = K_h 0.5 = 2 N m, half of τ_max.
    leader.x[:] = [0.0, -math.pi / 2 + 0.5, 0.0, 0.0]
    page = open_page(leader.source.url, PAD)
    page.evaluate("window.__pad.buttons[5].pressed = false")   # the enable released once, then held
    waits.until(lambda: leader.reason == "released", 10.0, "the pad's enable released")
    page.evaluate("window.__pad.buttons[5].pressed = true")
    waits.until(lambda: leader.q_d == (0.0, pytest.approx(-math.pi / 2)), 5.0, "full right on the left stick")
    # Before: the device 1.07 rad off neutral, the clamp's 4 N m (a full rumble); driving: half.
    rumbles = page.evaluate("window.__rumbles")
    assert rumbles and all(r == ["dual-rumble", 1, 1, 120] for r in rumbles[:2])
    last = lambda: page.evaluate("window.__rumbles[window.__rumbles.length - 1]")
    waits.until(lambda: last()[1] == pytest.approx(0.5, abs=0.01), 5.0, "the rumble at half the clamp")
    assert last()[0] == "dual-rumble" and last()[2] == last()[1]
    page.evaluate("window.__pad.buttons[5].pressed = false")
    waits.until(lambda: leader.q_d == (0.0, 0.0), 5.0, "the shoulder button released")


def test_a_safe_stop_shows_the_banner_rumbles_and_holding_on_does_not_restart(open_page, leader):
    page = open_page(leader.source.url, PAD.replace("i === 5", "false"))   # a pad, its enable not held
    waits.until(lambda: leader.reason == "released", 10.0, "the page's first input")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == FORWARD, 5.0, "W held")
    leader.link = "safe_stop"
    page.wait_for_selector("#banner.stop", timeout=10_000)
    assert leader.q_d == (0.0, 0.0)
    waits.until(lambda: ["dual-rumble", 1, 1, 600] in page.evaluate("window.__rumbles"), 5.0, "the stop's rumble")
    leader.link = "recovering"
    page.wait_for_selector("#banner.recover", timeout=10_000)
    waits.until(lambda: ["dual-rumble", 0, 0.5, 200] in page.evaluate("window.__rumbles"), 5.0, "the return's rumble")
    leader.link = "ok"
    back = leader.ticks()
    page.wait_for_selector("#banner", state="hidden", timeout=10_000)
    assert not any(leader.engaged_since(back)) and leader.reason == "re-arm"   # the link back, W held throughout
    page.keyboard.up("KeyW")
    waits.until(lambda: leader.reason == "released", 5.0, "W released")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == FORWARD, 5.0, "W pressed anew")


def test_a_course_is_drawn_timed_and_its_contact_lights_and_rumbles(open_page, tmp_path):
    """A gate at 1 m, a pole on the line at 2 m, the goal at 3 m, and the follower delivered at
    1 m/s straight on: the page's course line counts the gate and runs the timer, the contact shows
    while the seen pose overlaps the pole (1.64 to 2.36 m) with one strong rumble, the goal stops it."""
    sc = scenario.load(ROOT / "scenarios" / "paper.toml", ["operator.timeout_s=0.3", "task.gates=[[1.0, -1.0, 1.0, 1.0]]",
                                                            "task.goal=[3.0, 0.0, 0.5]", "task.circles=[[2.0, 0.0, 0.05]]"])
    lead = Leader(tmp_path, sc)
    try:
        page = open_page(lead.source.url, PAD)
        _controls(page)
        shows(page, "course", "0 of 1 passed; the timer starts at the first")
        lead.remote[:] = [1.0, 0.0]
        shows(page, "contact", "touching an obstacle")
        assert page.locator("#contact.on").count() == 1
        assert ["dual-rumble", 1, 0.3, 250] in page.evaluate("window.__rumbles")
        shows(page, "course", "goal in ")
        # the leader's clock from the gate to the goal: 1.5 m at 1 m/s a tick, the test's ticks slower than 1 kHz
        timed = lead.source.status["course"]
        assert page.locator("#course").text_content() == (
            f"goal in {timed['goal_s'] - timed['started_s']:.1f} s, 1 of 1 passed")
        assert timed["goal_s"] - timed["started_s"] >= 1.5
        shows(page, "contact", "clear")
    finally:
        lead.close()


def test_the_ghost_reaches_only_a_page_that_asks_for_it_and_d2_reaches_every_page(open_page, leader):
    leader.op.report({"kind": "truth", "t": 1.0, "pose": [0.5, 0.25, 0.1], "v": [0.2, 0.0], "d2": 0.123, "link": "ok"})
    frames = []
    page = open_page(leader.source.url)
    page.on("websocket", lambda ws: ws.on("framereceived", lambda f: frames.append(json.loads(f))))
    page.reload()
    _controls(page)
    shows(page, "d2", "123 ms")

    def statuses():   # Playwright hands over the frames while it runs: a short wait of its own first
        page.wait_for_timeout(20)
        return [f for f in frames if f["kind"] == "status"]

    waits.until(lambda: len(statuses()) > 3, 5.0, "statuses")
    assert all(f["truth"] is None for f in statuses())
    page.check("#ghost")
    waits.until(lambda: statuses()[-1]["truth"] is not None, 5.0, "the ghost asked for")
    assert statuses()[-1]["truth"] == {"pose": [0.5, 0.25, 0.1], "v": [0.2, 0.0], "link": "ok"}
    page.uncheck("#ghost")
    waits.until(lambda: statuses()[-1]["truth"] is None, 5.0, "the ghost switched off")


def test_a_second_page_is_a_viewer_and_every_page_reports_its_redraws(open_page, tmp_path):
    lead = Leader(tmp_path)
    try:
        first = open_page(lead.source.url)
        first.wait_for_selector("text=You control the robot.")
        second = open_page(lead.source.url)
        second.wait_for_selector("text=Viewer: another page controls the robot.")
        waits.until(lambda: lead.reason == "released", 10.0, "the controlling page's input")
        pressed = lead.ticks()
        second.keyboard.down("KeyW")
        assert not any(lead.engaged_since(pressed, 300))    # the viewer's key moves nothing
        first.keyboard.down("KeyW")
        waits.until(lambda: lead.q_d == FORWARD, 5.0, "the controlling page's W")
        waits.until(lambda: {"control", "viewer"} <= {r["role"] for r in lead.source.redraws}, 10.0,
                    "both pages' redraw reports (one a second, after the first)")
    finally:
        lead.close()
    info = json.loads((tmp_path / console.CONSOLE_FILE).read_text())
    assert info["pages"] == 2 and all(r["hz"] > 0 for r in info["redraw"])


def test_no_token_a_wrong_one_and_a_foreign_origin_are_refused(leader):
    url = leader.source.url
    for bad in (url.split("?")[0], url.replace("token=", "token=x"), url.replace("/?", "/page/console.js?token=x&")):
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(bad, timeout=5)
        assert e.value.code == 403, bad

    def upgrade(origin) -> int:
        """The status of a WebSocket upgrade of /ws with this Origin (101: accepted)."""
        conn = http.client.HTTPConnection("127.0.0.1", leader.source.port, timeout=5)
        conn.request("GET", f"/ws?token={leader.source.token}", headers={
            "Origin": origin, "Connection": "Upgrade", "Upgrade": "websocket", "Sec-WebSocket-Version": "13",
            "Sec-WebSocket-Key": base64.b64encode(b"0123456789abcdef").decode()})
        status = conn.getresponse().status
        conn.close()
        return status

    assert upgrade("http://evil.example") == 403
    assert upgrade(f"https://127.0.0.1:{leader.source.port}") == 403   # the page is served on http
    assert upgrade(f"http://127.0.0.1:{leader.source.port}") == 101


def test_a_port_in_use_is_one_line_naming_it(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(OperatorError, match=f"console: cannot serve on 127.0.0.1:{port}"):
            console.open_source(str(port), SC, tmp_path)
    with pytest.raises(OperatorError, match="console:x: the port must be a number"):
        console.open_source("x", SC, tmp_path)
    with pytest.raises(OperatorError, match="--console-bind 0.0.0.0: .* not with --insecure"):
        console.open_source("", SC, tmp_path, console.Serving("0.0.0.0"))
