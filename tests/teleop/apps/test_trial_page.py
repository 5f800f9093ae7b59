"""A person's trial from the participant's browser (Debian's chromium, driven by Playwright): a
`teleop trial` of two real-time console conditions of 3 s, its terminal input closed, so that the
ready page alone drives it. The page names condition 1 of 2; Ready opens that run's console, W is
held there; when the run ends the tab is back on the ready page, at condition 2; Enter (the key)
starts it; then the done screen. trials.parquet has the two rows; the URL was printed once. And a
failed condition as the page says it, the server in this process.
The ready server alone, fast: tests/teleop/trials/test_ready.py."""

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from host import retried
from playwright.sync_api import expect, sync_playwright

import readyscreen
import waits
from teleop.trials import ready, spec, table

CHROMIUM = "/usr/bin/chromium"
TRIAL = readyscreen.CONSOLE
URL = re.compile(r"ready page .*: (http://127\.0\.0\.1:\d+/\?token=\S+)")
# A condition's launch on the shared two-core host: its processes start, run 3 s, are assembled.
RUN_S = 120


class Trial:
    """`teleop trial` as a process; its stderr (the experimenter's terminal) read as it comes."""

    def __init__(self, path: Path, out: Path):
        self.proc = subprocess.Popen([sys.executable, "-m", "teleop.apps.cli", "trial", str(path), "--participant",
                                      "P1", "--out", str(out), "--rerun", "off", "--record", "summary"],
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.err: list[str] = []
        self.reader = threading.Thread(target=lambda: self.err.extend(iter(self.proc.stderr.readline, "")), daemon=True)
        self.reader.start()

    def url(self) -> str:
        return waits.until(lambda: next((m.group(1) for m in map(URL.search, list(self.err)) if m), None), 60.0,
                           "the ready page's URL", procs=[self.proc])

    def stderr(self) -> str:
        return "".join(self.err)


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} missing: install Debian's chromium (apt-get install chromium)")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


def test_the_participant_goes_from_ready_page_to_console_and_back_through_the_trial(browser, tmp_path):
    path = tmp_path / "trial.toml"
    path.write_text(TRIAL)
    first, second = (c.name for c in spec.load(path).order(0))

    def attempt(k: int):
        out = tmp_path / f"out-{k}"
        trial = Trial(path, out)
        context = browser.new_context()
        try:
            page = context.new_page()
            page.goto(trial.url())
            expect(page.locator("#who")).to_have_text("Participant P1, trial trial", timeout=10_000)
            expect(page.locator("#ready-title")).to_have_text(f"Condition 1 of 2: {first}", timeout=10_000)
            expect(page.locator("#shown")).to_have_text("course" + "b" + "duration" + "3 s")
            page.get_by_role("button", name="Ready").click()
            t0 = time.monotonic()
            expect(page.get_by_text("You control the robot.")).to_be_visible(timeout=RUN_S * 1000)
            t1 = time.monotonic()
            assert "next=" in page.url and page.url.startswith("http://127.0.0.1:")
            # The console's server answers as soon as it listens, before the run has started; the
            # leader's first status says it has (hands off, released: no key held yet). A key
            # pressed before that is held since the start, which the safety rules make re-arm.
            expect(page.locator("#hands")).to_have_text(re.compile("^off"), timeout=RUN_S * 1000)
            page.keyboard.down("KeyW")   # the console drives: held until the run ends
            expect(page.locator("#hands")).to_have_text(re.compile("^on"), timeout=10_000)
            expect(page.locator("#ready-title")).to_have_text(f"Condition 2 of 2: {second}", timeout=RUN_S * 1000)
            t2 = time.monotonic()
            page.keyboard.up("KeyW")
            expect(page.locator("#failed")).to_be_hidden()
            page.keyboard.press("Enter")   # the key, as the button
            expect(page.get_by_text("You control the robot.")).to_be_visible(timeout=RUN_S * 1000)
            expect(page.locator("#done-title")).to_have_text("Done, thank you!", timeout=RUN_S * 1000)
            expect(page.locator("#done-text")).to_have_text("All 2 conditions are over.")
            trial.proc.wait(timeout=60)
            trial.reader.join(10)
        finally:
            context.close()
            trial.proc.kill()
        assert trial.proc.returncode == 0, trial.stderr()[-3000:]
        err = trial.stderr()
        assert len(URL.findall(err)) == 1 and "P1 is ready (the page)" in err
        rows = table.read(out)
        assert [(r["condition"], r["outcome"]) for r in rows] == [(first, "completed"), (second, "completed")]
        # W held on the first console only: the first run drove, the second stood
        assert rows[0]["path_length_m"] > 0.02 and rows[1]["path_length_m"] < 0.01, [r["path_length_m"] for r in rows]
        print(f"Ready to the console {t1 - t0:.1f} s, the console to the next ready screen {t2 - t1:.1f} s "
              f"(the first run's wall time {rows[0]['wall_s']:.1f} s)", file=sys.stderr)

    retried(attempt)


def test_a_failed_condition_is_said_on_the_next_screen_and_at_the_end(browser, tmp_path):
    """The ready server in this process, the runner's calls made by the test (no launch)."""
    path = tmp_path / "trial.toml"
    path.write_text(TRIAL)
    trial = spec.load(path)
    first, second = trial.order(0)
    terminal = readyscreen.Terminal()
    context = browser.new_context()
    try:
        with ready.Screen(trial, "P1", stdin=terminal.stdin) as screen:
            page = context.new_page()
            waiting = readyscreen.Waiting(screen, first, 0, tmp_path / first.name)
            page.goto(screen.url)
            expect(page.locator("#ready-title")).to_have_text(f"Condition 1 of 2: {first.name}", timeout=10_000)
            expect(page.locator("#failed")).to_be_hidden()
            page.get_by_role("button", name="Ready").click()
            assert waiting.result() is True
            expect(page.locator("#running-text")).to_have_text("Starting…", timeout=10_000)   # no console yet
            screen.ended(first, 0, "follower exited with status 1")
            waiting = readyscreen.Waiting(screen, second, 1, tmp_path / second.name)
            expect(page.locator("#ready-title")).to_have_text(f"Condition 2 of 2: {second.name}", timeout=10_000)
            expect(page.locator("#failed")).to_have_text(
                f"Condition 1 ({first.name}) could not finish: follower exited with status 1. "
                "The trial goes on with the next one.")
            expect(page.get_by_role("button", name="Ready")).to_be_focused()
            terminal.type("")   # the experimenter starts this one
            assert waiting.result() is True
            expect(page.locator("#running-text")).to_have_text("This condition is running.", timeout=10_000)
            screen.ended(second, 1, None)
            screen.finished(stopped=False)
            expect(page.locator("#done-text")).to_have_text(
                f"All 2 conditions are over. (condition 1 ({first.name}) could not finish: the experimenter knows.)",
                timeout=10_000)
    finally:
        context.close()
        terminal.close()
