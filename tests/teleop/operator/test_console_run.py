"""A real-time launch driven from the console in a real browser, one run shared by the checks: Test
B s0, `--operator console --console-bind 0.0.0.0` (so the page is served over TLS with the run's
certificate), the ghost on. The page holds W for 3 s (the screenshot of docs/figures/console.png is
taken then), lets go, presses again, and holds W through a dropout set with `teleop netem set
--run DIR` while the run goes; once the link is back it lets go and presses anew.

Claims, each with its stated bound: W held 3 s drives the follower past HOLD_V; released, it falls
below STOP_V within STOP_S; the safe-stop banner shows within BANNER_S of the leader's safe stop;
held through the stop, nothing moves until W is pressed anew. The run is a real-time one on a
shared host: tests/helpers/host.py judges a starved host's failures inconclusive."""

import json
import re
import shutil
import ssl
import subprocess
import sys
import time
from pathlib import Path

import host
import numpy as np
import pyarrow.parquet as pq
import pytest
import rrd_read
import waits
from pages import shows

from teleop import recording
from teleop.apps.cli import main as teleop_main
from teleop.config import scenario
from teleop.operator import console, stream
from teleop.recording import entities
from teleop.results import record

ROOT = Path(__file__).resolve().parents[3]
FIGURE = ROOT / "docs" / "figures" / "console.png"
DURATION_S = 30
HOLD_V, STOP_V, STOP_S = 0.4, 0.2, 3.0      # m/s, m/s, s
BANNER_S = 0.5                              # s: the status goes out at 30 Hz; a page draws at its next frame
DROPOUT_S = 2.0
K_G = scenario.load(ROOT / "scenarios" / "test_b.toml").coupling.k_g   # (m/s)/rad: q_m to the follower's command


def _time(page) -> float:
    """The run's time the page shows [s]."""
    return float(page.inner_text("#time").split()[0])


def _drive(open_page, tmp_path, k: int) -> dict:
    """One launch driven as the module docstring says; what the page showed along the way, with
    the run's directory."""
    out = tmp_path / f"run{k}"
    cmd = [sys.executable, "-m", "teleop.apps.cli", "launch", str(ROOT / "scenarios" / "test_b.toml"), "--case", "s0",
           "--duration", str(DURATION_S), "--operator", "console", "--console-bind", "0.0.0.0",
           "--set", "operator.timeout_s=0.3", "--record", "control", "--out", str(out)]
    seen = {"out": out, "screenshot": tmp_path / f"console{k}.png"}
    stderr = tmp_path / f"launch{k}.stderr"
    with stderr.open("w") as err:   # a file, not a pipe: nothing the launcher writes can block it
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err)
    try:
        url_file = waits.until(lambda: next(iter(tmp_path.glob(f".{out.name}.partial-*/leader/console.url")), None),
                               120.0, "the console's URL", procs=[proc])
        printed = url_file.read_text().strip()
        seen["port"] = int(re.search(r":(\d+)/", printed).group(1))
        seen["served"] = ssl.get_server_certificate(("127.0.0.1", seen["port"]))
        seen["certificate"] = (url_file.parent.parent / "certs" / "leader.pem").read_text()
        page = open_page(f"https://127.0.0.1:{seen['port']}/?{printed.split('?', 1)[1]}", ignore_https_errors=True)
        page.wait_for_selector("text=You control the robot.", timeout=30_000)
        page.check("#ghost")
        shows(page, "hands", "off (released)", 30_000)
        page.keyboard.down("KeyW")
        shows(page, "hands", "on")
        page.wait_for_timeout(3000)   # the hold itself is the test's input: 3 s of W
        seen["d2"] = page.inner_text("#d2")
        page.screenshot(path=str(seen["screenshot"]))   # docs' figure, once the attempt passes
        page.keyboard.up("KeyW")
        page.wait_for_timeout(STOP_S * 1000 + 500)
        page.keyboard.down("KeyW")
        shows(page, "hands", "on")
        page.wait_for_timeout(1000)
        start = _time(page) + 1.0   # (the page shows the leader's time a status behind)
        seen["set_wall_ns"] = time.time_ns()
        assert teleop_main(["netem", "set", "--run", str(out), "--direction", "both",
                            f"dropout={start:.3f}:{DROPOUT_S}"]) == 0
        page.wait_for_selector("#banner.stop", timeout=10_000)
        seen["banner_ms"] = float(page.get_attribute("#banner", "data-safe-stop-at"))
        shows(page, "link", "ok", 15_000)                        # the link back, W held throughout
        shows(page, "hands", "off (re-arm)")
        page.wait_for_timeout(1000)
        page.keyboard.up("KeyW")
        shows(page, "hands", "off (released)")
        page.keyboard.down("KeyW")
        shows(page, "hands", "on")
        page.wait_for_timeout(2000)
        page.keyboard.up("KeyW")
        seen["ended_at"] = _time(page)
        proc.wait(timeout=180)
    finally:
        proc.kill()
        seen["stderr"] = stderr.read_text()
    assert proc.returncode == 0, seen["stderr"][-2000:]
    assert seen["ended_at"] < DURATION_S - 1, f"the drive outlasted the run ({seen['ended_at']} s)"
    return seen


def _runs(engaged: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) tick of each run of engaged ticks, in order."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], engaged.astype(int), [0]])))
    return list(zip(edges[::2], edges[1::2] - 1))


class Drive:
    """What the run left: the operator stream, the follower's velocity, the leader's events."""

    def __init__(self, seen: dict):
        self.seen, out = seen, seen["out"]
        self.ops = pq.read_table(out / "leader" / stream.FILE_NAME).to_pydict()
        self.t = np.array(self.ops["t_s"])
        self.holds = _runs(np.array(self.ops["engaged"]))
        traj = np.load(out / "trajectory.npz")
        self.tv, self.v = traj["t"], traj["v_s"][:, 0]
        self.command = traj["used2"][:, 0] * K_G   # the follower's velocity command as it used it [m/s]
        self.events = waits.events(out / "leader" / "events.jsonl")
        # The leader's safe stop of the dropout: its first after the dropout was set.
        self.stop = waits.safe_stop_after(out / "leader" / "events.jsonl", seen["set_wall_ns"])

    def v_between(self, t0: float, t1: float) -> np.ndarray:
        return self.v[(self.tv >= t0) & (self.tv <= t1)]

    def command_between(self, t0: float, t1: float) -> np.ndarray:
        return self.command[(self.tv >= t0) & (self.tv <= t1)]

    def timing_claims(self) -> None:
        """The claims with a time in them (the module docstring's bounds)."""
        (first, last), (again, _), *_ = self.holds
        assert self.t[last] - self.t[first] > 2.5, "W held about 3 s"
        assert self.v_between(self.t[first], self.t[last]).max() > HOLD_V
        released = self.t[last]   # and at rest from STOP_S after it until the next press
        assert np.abs(self.v_between(released + STOP_S, self.t[again])).max() < STOP_V
        assert self.stop is not None, "no safe stop after the dropout was set"
        late_s = (self.seen["banner_ms"] - self.stop["wall_ns"] * 1e-6) * 1e-3
        assert -0.05 < late_s < BANNER_S, f"the banner {late_s:.3f} s after the leader's safe stop"


@pytest.fixture(scope="module")
def drive(browser, tmp_path_factory):
    tmp = tmp_path_factory.mktemp("console-run")
    contexts = []

    def open_page(url, **context):
        contexts.append(browser.new_context(**context))
        page = contexts[-1].new_page()
        page.goto(url)
        return page

    def attempt(k):
        from playwright.sync_api import Error as PageError

        try:
            d = Drive(_drive(open_page, tmp, k))
            d.timing_claims()
            shutil.copyfile(d.seen["screenshot"], FIGURE)   # only a passing attempt's page goes in the docs
            return d
        except PageError as exc:   # the page did not show what the drive waits for: a failed attempt
            raise AssertionError(f"the page: {str(exc).splitlines()[0]}") from exc
        finally:
            for c in contexts:
                c.close()
            contexts.clear()

    return host.retried(attempt)   # real time on a shared host: tests/helpers/host.py


def test_w_held_drives_released_stops_and_a_dropout_shows_the_banner_in_time(drive):
    drive.timing_claims()   # (first checked in the fixture, so that a starved host's run is tried again)


def test_held_through_the_stop_nothing_moves_until_enable_is_pressed_anew(drive):
    stop = drive.stop
    back = next(e for e in drive.events if e["t"] > stop["t"] and e["to"] == "ok")
    (_, driving), (anew, _) = [h for h in drive.holds if drive.t[h[0]] < stop["t"]][-1], \
        next(h for h in drive.holds if drive.t[h[0]] > stop["t"])
    assert drive.t[driving] <= stop["t"] < back["t"] < drive.t[anew]       # the hands off from the stop to the press
    reasons = drive.ops["reason"][driving + 1:anew]
    assert "re-arm" in reasons and "released" in reasons and not any(drive.ops["engaged"][driving + 1:anew])
    # From the link's return to the new press the robot's command k_g q_m stays at rest (the device
    # came back to neutral through the stop), and the robot nearly: Test B's adaptive law, its
    # weights frozen since the stop at what driving taught them, pushes it at up to 0.06 m/s
    # (tests/teleop/link/test_supervision.py).
    assert np.abs(drive.command_between(back["t"], drive.t[anew])).max() < 0.03
    assert np.abs(drive.v_between(back["t"], drive.t[anew])).max() < 0.1
    assert drive.v_between(drive.t[anew], drive.t[anew] + 2.0).max() > STOP_V   # and drives again after it


def test_the_page_was_served_over_tls_with_the_run_s_certificate_and_showed_d2_and_the_ghost(drive):
    seen = drive.seen
    assert ssl.PEM_cert_to_DER_cert(seen["served"]) == ssl.PEM_cert_to_DER_cert(seen["certificate"])
    assert "warning: the operator's console listens on 0.0.0.0" in seen["stderr"]
    assert re.fullmatch(r"\d+ ms", seen["d2"]), seen["d2"]
    assert FIGURE.stat().st_mtime > time.time() - 3600


def test_the_operator_stream_is_in_the_recording_and_its_figures_in_the_metrics(drive):
    out = drive.seen["out"]
    t, v = rrd_read.read_scalars(out / recording.FILE_NAME)[1][entities.operator_path()]
    stride = record.stride("control", 1_000_000)
    fields = [s.field for s in entities.operator_series()]
    assert np.array_equal(t, np.arange(0, len(drive.t), stride) * 1_000_000)
    assert np.array_equal(v[:, fields.index("engaged")], drive.ops["engaged"][::stride])
    assert np.array_equal(v[:, fields.index("q_d_1")], drive.ops["q_d1"][::stride])
    m = json.loads((out / "metrics.json").read_text())["operator"]
    assert m["count"] > 1000 and 0 < m["latency_ms"]["p50"] <= m["latency_ms"]["p99"] <= m["latency_ms"]["max"]
    assert m["pages"] == 1 and m["redraw_hz"]["count"] > 5 and m["redraw_hz"]["min"] > 0
    assert m["engaged_s"] == pytest.approx(sum(drive.t[b] - drive.t[a] for a, b in drive.holds), abs=0.1)
    info = json.loads((out / "leader" / console.CONSOLE_FILE).read_text())
    assert info["pages"] == 1
