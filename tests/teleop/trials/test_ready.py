"""The ready screen's server without a browser: the token and the Origin are checked, a Ready is
taken only for the condition the screen waits for, and the state the page shows follows the
runner (ready, running with its console once the leader serves it, a failure said on the next
screen, done or stopped); the terminal answers too, and its end leaves the page to answer. The
page in a real browser through a whole trial: tests/teleop/apps/test_trial_page.py."""

import http.client
import json
from pathlib import Path

import pytest

import readyscreen
import waits
from teleop.trials import ready, spec

TRIAL = readyscreen.CONSOLE


@pytest.fixture
def trial(tmp_path) -> spec.Trial:
    (tmp_path / "trial.toml").write_text(TRIAL)
    return spec.load(tmp_path / "trial.toml")


@pytest.fixture
def screen(trial):
    terminal = readyscreen.Terminal()
    with ready.Screen(trial, "P1", stdin=terminal.stdin) as s:
        s.terminal = terminal
        yield s
    terminal.close()


def _request(s: ready.Screen, method: str, path: str, token: str | None = None, origin: str | None = None,
             body: dict | None = None, host: str = "127.0.0.1") -> tuple[int, str]:
    """host: the name the request says it asked for (its Host), its address 127.0.0.1 all the same."""
    conn = http.client.HTTPConnection("127.0.0.1", s.server.port, timeout=5)
    headers = {"Host": f"{host}:{s.server.port}", **({"Origin": origin} if origin else {})}
    token = s.server.token if token is None else token
    conn.request(method, f"{path}?token={token}", body=None if body is None else json.dumps(body), headers=headers)
    resp = conn.getresponse()
    out = resp.status, resp.read().decode()
    conn.close()
    return out


def _state(s: ready.Screen) -> dict:
    status, text = _request(s, "GET", "/state")
    assert status == 200, text
    return json.loads(text)


def test_no_token_a_wrong_one_and_a_foreign_origin_are_refused(screen):
    own = f"http://127.0.0.1:{screen.server.port}"
    for path in ("/", "/state", "/page/ready.js"):
        assert _request(screen, "GET", path, token="")[0] == 403
        assert _request(screen, "GET", path, token=screen.server.token + "x")[0] == 403
        assert _request(screen, "GET", path)[0] == 200
    assert _request(screen, "GET", "/page/console.js")[0] == 404
    assert _request(screen, "POST", "/ready", token="", origin=own, body={"position": 1})[0] == 403
    assert _request(screen, "POST", "/ready", origin="http://evil.example", body={"position": 1})[0] == 403
    assert _request(screen, "POST", "/ready", body={"position": 1})[0] == 403   # no Origin: not a page of ours
    assert _request(screen, "POST", "/ready", origin=own, body={"position": 1})[0] == 409   # not waiting yet
    assert screen.url == f"{own}/?token={screen.server.token}"


def test_the_state_follows_the_runner_from_ready_to_done(screen, trial, tmp_path):
    own = f"http://localhost:{screen.server.port}"   # a page opened as localhost is the server's own too
    first, second = trial.order(0)
    assert _state(screen)["phase"] == "starting"
    run_dir = tmp_path / "out" / "P1" / first.name
    waiting = readyscreen.Waiting(screen, first, 0, run_dir)
    s = _state(screen)
    assert (s["phase"], s["position"], s["total"], s["condition"], s["participant"]) == ("ready", 1, 2, first.name, "P1")
    assert s["shown"] == [["course", "b"], ["duration_s", "3 s"]] and s["last"] is None
    assert _request(screen, "POST", "/ready", origin=own, host="localhost", body={"position": 2})[0] == 409   # not that one
    assert _request(screen, "POST", "/ready", origin=own, host="localhost", body={"position": True})[0] == 400
    assert _request(screen, "POST", "/ready", origin=own, body={"position": 1})[0] == 403   # asked for as 127.0.0.1
    assert _request(screen, "POST", "/ready", origin=own, host="localhost", body={"position": 1})[0] == 200
    assert waiting.result() is True
    s = _state(screen)
    assert (s["phase"], s["position"], s["console"]) == ("running", 1, None)   # the leader serves no console yet
    leader = tmp_path / "out" / "P1" / f".{first.name}.partial-abc" / "leader"
    leader.mkdir(parents=True)
    (leader / "console.url").write_text("http://127.0.0.1:1234/?token=t\n")
    assert _state(screen)["console"] == "http://127.0.0.1:1234/?token=t"
    screen.ended(first, 0, "follower exited with status 1")

    waiting = readyscreen.Waiting(screen, second, 1, tmp_path / "out" / "P1" / second.name)
    s = _state(screen)
    assert (s["phase"], s["position"], s["console"]) == ("ready", 2, None)
    assert s["last"] == {"position": 1, "condition": first.name, "error": "follower exited with status 1"}
    screen.terminal.type("")   # Enter on the terminal starts it too
    assert waiting.result() is True and _state(screen)["phase"] == "running"
    screen.ended(second, 1, None)
    screen.finished(stopped=False)
    s = _state(screen)
    assert (s["phase"], s["last"]["error"], [f["condition"] for f in s["failed"]]) == ("done", None, [first.name])
    assert screen.fetched == s["version"]   # the page has the last screen: the server may go


def test_q_on_the_terminal_stops_and_its_end_leaves_the_page_to_answer(screen, trial, tmp_path):
    first = trial.order(0)[0]
    waiting = readyscreen.Waiting(screen, first, 0, tmp_path / first.name)
    screen.terminal.type("q")
    assert waiting.result() is False
    screen.finished(stopped=True)
    assert _state(screen)["phase"] == "stopped"
    waiting = readyscreen.Waiting(screen, first, 0, tmp_path / first.name)
    screen.terminal.close()   # the end of the input is no answer
    waits.until(lambda: screen._terminal_over, 5.0, "the end of the terminal's input")
    assert waiting.thread.is_alive()
    own = f"http://127.0.0.1:{screen.server.port}"
    assert _request(screen, "POST", "/ready", origin=own, body={"position": 1})[0] == 200
    assert waiting.result() is True


def test_an_answer_given_while_a_condition_ran_does_not_start_the_next(screen, trial, tmp_path):
    first, second = trial.order(0)
    waiting = readyscreen.Waiting(screen, first, 0, tmp_path / first.name)
    screen.terminal.type("")
    assert waiting.result() is True
    screen.terminal.type("")   # pressed during the run
    waits.until(lambda: not screen.answers.empty(), 5.0, "the stray Enter read")
    waiting = readyscreen.Waiting(screen, second, 1, tmp_path / second.name)
    assert waiting.thread.is_alive() and screen.state["phase"] == "ready"
    screen.terminal.type("")
    assert waiting.result() is True


def test_show_names_keys_of_a_condition(tmp_path):
    (tmp_path / "trial.toml").write_text(TRIAL.replace('show = ["course", "duration_s"]', 'show = ["gain"]'))
    with pytest.raises(spec.TrialError, match=r"trial.toml: \[trial\] show must be a list of course, scheme, "):
        spec.load(tmp_path / "trial.toml")
    (tmp_path / "trial.toml").write_text(TRIAL.replace('show = ["course", "duration_s"]\n', ""))
    assert spec.load(tmp_path / "trial.toml").show == spec.SHOW
