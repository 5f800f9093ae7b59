"""The web console in a real browser (Debian's chromium, driven by Playwright): the keys, the
stick and a gamepad drive; a release, a hidden page or a closed socket lets go; the token, the
Origin and the one controlling page hold. The leader here is the console's LiveOperator ticked
at 1 kHz by a thread of the test, on a device state and a delivered velocity the test sets."""

import base64
import http.client
import math
import re
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from playwright.sync_api import expect, sync_playwright

import waits
from teleop.config import scenario
from teleop.operator import OperatorError, console, stream
from teleop.operator.live import LiveOperator
from teleop.site.course import CourseView

ROOT = Path(__file__).resolve().parents[3]
CHROMIUM = "/usr/bin/chromium"
# The input timeout of these tests: a browser on the shared two-core test host, loaded by the
# suite, misses its frames for longer than the product's 0.1 s now and then.
SC = scenario.load(ROOT / "scenarios" / "paper.toml", ["operator.timeout_s=0.3"])
TIMEOUT_S = SC.operator.timeout_s


class Leader:
    """The console's operator ticked at 1 kHz: q_d lands in `rows`, as in the leader's loop."""

    def __init__(self, tmp: Path, sc=SC):
        self.rows = np.array([[-np.inf, np.inf, 0.0, 0.0]])
        self.source = console.open_source("", sc, tmp)
        self.op = LiveOperator(self.source, sc, self.rows, tmp / "operator.parquet",
                               CourseView(sc) if sc.task.active else None)   # as the leader site gives it
        self.x, self.remote, self.link = np.zeros(4), np.zeros(2), "ok"
        self.running = True
        t0 = time.monotonic()
        self.op.start(lambda: time.monotonic() - t0)
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while self.running:
            self.op.tick(self.op.clock(), self.link == "safe_stop", self.link, self.x, self.remote)
            time.sleep(0.001)

    @property
    def q_d(self):
        return tuple(self.rows[0, 2:])

    def ticks(self) -> int:
        return len(self.op.writer.rows["t_s"])

    def engaged_since(self, n: int, more: int = 200) -> list[bool]:
        """Whether each tick from the n-th drove, once `more` ticks have run past it."""
        waits.until(lambda: self.ticks() >= n + more, 10.0, f"{more} ticks")
        return self.op.writer.rows["engaged"][n:n + more]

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


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} missing: install Debian's chromium (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox", "--autoplay-policy=no-user-gesture-required"])
        yield b
        b.close()


@pytest.fixture
def open_page(browser):
    """A page of its own context on the console (closed after the test: an open page keeps drawing)."""
    contexts = []

    def open_(url, init_script=None):
        contexts.append(browser.new_context())
        page = contexts[-1].new_page()
        if init_script:
            page.add_init_script(init_script)
        page.goto(url)
        return page

    yield open_
    for c in contexts:
        c.close()


def _shows(page, element_id, prefix):
    """Wait until the element's text starts with prefix (a selector: the page's policy forbids eval)."""
    expect(page.locator(f"#{element_id}")).to_have_text(re.compile("^" + re.escape(prefix)), timeout=10_000)


def test_hold_w_drives_forward_and_release_lets_go_at_once(open_page, leader):
    page = open_page(leader.source.url)
    page.wait_for_selector("text=You control the robot.")
    waits.until(lambda: leader.reason == "released", 5.0, "the page's first input (nothing held)")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == (1.0, 0.0), 5.0, "W held: full forward")
    page.keyboard.down("KeyA")
    waits.until(lambda: leader.q_d[1] == pytest.approx(math.pi / 2), 5.0, "A too: a full left turn")
    page.keyboard.up("KeyA")
    page.keyboard.up("KeyW")
    released = time.monotonic()
    waits.until(lambda: leader.q_d == (0.0, 0.0) and leader.reason == "released", 5.0, "W released")
    assert time.monotonic() - released < 0.5
    _shows(page, "hands", "off")


def test_a_hidden_page_and_a_closed_socket_take_the_hands_off(open_page, leader):
    page = open_page(leader.source.url)
    waits.until(lambda: leader.reason == "released", 10.0, "the page's first input")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == (1.0, 0.0), 5.0, "W held")
    page.evaluate("Object.defineProperty(document, 'hidden', {value: true, configurable: true});"
                  "document.dispatchEvent(new Event('visibilitychange'))")
    waits.until(lambda: leader.q_d == (0.0, 0.0), 5.0, "the page hidden")
    page.evaluate("Object.defineProperty(document, 'hidden', {value: false, configurable: true})")
    page.keyboard.up("KeyW")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == (1.0, 0.0), 5.0, "visible again, W pressed anew")
    page.close()   # W still held: the socket closes, the input stops
    closed = time.monotonic()
    waits.until(lambda: leader.reason == "timeout", 5.0, "the socket closed")
    assert leader.q_d == (0.0, 0.0) and time.monotonic() - closed < TIMEOUT_S + 1.0


PAD = """
window.__rumbles = [];
const pad = { id: "scripted pad", index: 0, connected: true, mapping: "standard", timestamp: 0,
  axes: [1.0, 0.0, 0.0, 0.0],
  buttons: Array.from({length: 17}, (_, i) => ({pressed: i === 5, touched: i === 5, value: i === 5 ? 1 : 0})),
  vibrationActuator: { type: "dual-rumble",
    playEffect: (kind, p) => { window.__rumbles.push([kind, p.strongMagnitude, p.weakMagnitude]); return Promise.resolve("complete"); } } };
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
    assert rumbles and all(r == ["dual-rumble", 1, 1] for r in rumbles[:2])
    last = lambda: page.evaluate("window.__rumbles[window.__rumbles.length - 1]")
    waits.until(lambda: last()[1] == pytest.approx(0.5, abs=0.01), 5.0, "the rumble at half the clamp")
    assert last()[0] == "dual-rumble" and last()[2] == last()[1]
    page.evaluate("window.__pad.buttons[5].pressed = false")
    waits.until(lambda: leader.q_d == (0.0, 0.0), 5.0, "the shoulder button released")


def test_a_safe_stop_shows_the_banner_and_holding_on_does_not_restart(open_page, leader):
    page = open_page(leader.source.url)
    waits.until(lambda: leader.reason == "released", 10.0, "the page's first input")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == (1.0, 0.0), 5.0, "W held")
    leader.link = "safe_stop"
    page.wait_for_selector("#banner.stop", timeout=10_000)
    assert leader.q_d == (0.0, 0.0)
    leader.link = "ok"
    back = leader.ticks()
    page.wait_for_selector("#banner", state="hidden", timeout=10_000)
    assert not any(leader.engaged_since(back)) and leader.reason == "re-arm"   # the link back, W held throughout
    page.keyboard.up("KeyW")
    waits.until(lambda: leader.reason == "released", 5.0, "W released")
    page.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == (1.0, 0.0), 5.0, "W pressed anew")


def test_a_course_is_drawn_timed_and_its_contact_lights_and_rumbles(open_page, tmp_path):
    """A gate at 1 m, a pole on the line at 2 m, the goal at 3 m, and the follower delivered at
    1 m/s straight on: the page's course line counts the gate and runs the timer, the contact shows
    while the seen pose overlaps the pole (1.64 to 2.36 m) with one strong rumble, the goal stops it."""
    sc = scenario.load(ROOT / "scenarios" / "paper.toml", ["operator.timeout_s=0.3", "task.gates=[[1.0, -1.0, 1.0, 1.0]]",
                                                            "task.goal=[3.0, 0.0, 0.5]", "task.circles=[[2.0, 0.0, 0.05]]"])
    lead = Leader(tmp_path, sc)
    try:
        page = open_page(lead.source.url, PAD)
        page.wait_for_selector("text=You control the robot.")
        _shows(page, "course", "0 of 1 passed; the timer starts at the first")
        lead.remote[:] = [1.0, 0.0]
        _shows(page, "contact", "touching an obstacle")
        assert page.locator("#contact.on").count() == 1
        assert ["dual-rumble", 1, 0.3] in page.evaluate("window.__rumbles")
        _shows(page, "course", "goal in ")
        # the leader's clock from the gate to the goal: 1.5 m at 1 m/s a tick, the test's ticks slower than 1 kHz
        timed = lead.source.status["course"]
        assert page.locator("#course").text_content() == (
            f"goal in {timed['goal_s'] - timed['started_s']:.1f} s, 1 of 1 passed")
        assert timed["goal_s"] - timed["started_s"] >= 1.5
        _shows(page, "contact", "clear")
    finally:
        lead.close()


def test_a_second_page_is_a_viewer(open_page, leader):
    first = open_page(leader.source.url)
    first.wait_for_selector("text=You control the robot.")
    second = open_page(leader.source.url)
    second.wait_for_selector("text=Viewer: another page controls the robot.")
    waits.until(lambda: leader.reason == "released", 10.0, "the controlling page's input")
    pressed = leader.ticks()
    second.keyboard.down("KeyW")
    assert not any(leader.engaged_since(pressed, 300))    # the viewer's key moves nothing
    first.keyboard.down("KeyW")
    waits.until(lambda: leader.q_d == (1.0, 0.0), 5.0, "the controlling page's W")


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


FIGURE = ROOT / "docs" / "figures" / "console.png"


def test_a_real_run_driven_from_the_page(open_page, tmp_path):
    """A real-time launch with the console: W held 3 s drives the follower past 0.4 m/s, and
    released, the follower falls below 0.2 m/s within 3 s; the page's screenshot goes to docs/."""
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "teleop.apps.cli", "launch", str(ROOT / "scenarios" / "test_b.toml"), "--case", "s0",
           "--duration", "12", "--operator", "console", "--set", "operator.timeout_s=0.3", "--rerun", "off",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url_file = waits.until(lambda: next(iter(tmp_path.glob(".run.partial-*/leader/console.url")), None), 120.0,
                               "the console's URL", procs=[proc])
        page = open_page(url_file.read_text().strip())
        page.wait_for_selector("text=You control the robot.", timeout=30_000)
        _shows(page, "hands", "off (released)")
        page.keyboard.down("KeyW")
        _shows(page, "hands", "on")
        page.wait_for_timeout(3000)   # the hold itself is the test's input: 3 s of W
        page.screenshot(path=str(FIGURE))
        page.keyboard.up("KeyW")
        _, err = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    ops = pq.read_table(out / "leader" / stream.FILE_NAME).to_pydict()
    engaged = np.array(ops["engaged"])
    first, last = np.flatnonzero(engaged)[[0, -1]]
    v = np.load(out / "trajectory.npz")["v_s"][:, 0]
    assert last - first > 2500, "W held about 3 s"
    assert v[first:last + 1].max() > 0.4
    assert np.abs(v[last + 3000:]).max() < 0.2 if last + 3000 < len(v) else False, "no 3 s left after the release"
