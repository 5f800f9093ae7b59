"""The site process's entry point: bad input is one line and exit status 2, before anything is
written; a run that fails, and a bug, exit 1 with one line, and meta.json says how the site ended."""

import json
import socket
from pathlib import Path

import pytest

from teleop.apps import health
from teleop.net import pacing, process, transport
from teleop.site import loop, ports

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"


@pytest.mark.parametrize("site", ["leader", "follower"])
@pytest.mark.parametrize("args, says", [
    (["--scenario", "missing.toml"], "no such scenario file"),
    (["--scenario", str(SCENARIO), "--set", "delay.strict=true", "--set", "delay.d2=constant:5"],
     "exceeds the bound T2 = 0.4 s"),
    (["--scenario", str(SCENARIO), "--set", "delay.d2=constant:-0.1"], "is negative"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, monkeypatch, site, args, says):
    monkeypatch.setattr(process, "install_sigterm_handler", lambda: None)   # keep pytest's own handlers
    monkeypatch.setattr(pacing, "tighten_timer_slack", lambda: None)
    out = tmp_path / site
    assert loop.site_main(site, [*args, "--run-id", "r1", "--insecure", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"{site}: error: ") and says in err and err.count("\n") == 1, err
    assert not out.exists()


def _site_main(monkeypatch, site, args):
    monkeypatch.setattr(process, "install_sigterm_handler", lambda: None)   # keep pytest's own handlers
    monkeypatch.setattr(pacing, "tighten_timer_slack", lambda: None)
    return loop.site_main(site, ["--scenario", str(SCENARIO), "--duration", "1", "--run-id", "r1", "--insecure", *args])


def _errors(capsys) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if "warning: --insecure" not in ln]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_follower_with_no_proxy_to_reach_exits_1_and_says_it_failed(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(ports, "CONNECT_TIMEOUT_MS", 200)
    out = tmp_path / "follower"
    assert _site_main(monkeypatch, "follower", ["--connect", f"tcp/127.0.0.1:{_free_port()}", "--out", str(out)]) == 1
    (line,) = _errors(capsys)
    assert line.startswith("follower: cannot open zenoh session"), line
    meta = json.loads((out / "meta.json").read_text())
    assert meta["outcome"].startswith("failed: cannot open zenoh session") and meta["rows"] == 0, meta
    assert not health.check_site("follower", out)[0]


def test_an_internal_fault_is_a_bug_exit_1_one_line_and_its_traceback_beside_the_outputs(tmp_path, capsys,
                                                                                         monkeypatch):
    def broken_invariant(*args):
        raise ValueError("injected fault")   # a ValueError, but not the user's: nothing of the input was wrong

    monkeypatch.setattr(loop, "join", broken_invariant)
    out = tmp_path / "leader"
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    assert _site_main(monkeypatch, "leader", ["--direct", "--listen", endpoint, "--out", str(out)]) == 1
    (line,) = _errors(capsys)
    trace = out / "traceback.txt"
    assert line == (f"leader: internal error: ValueError: injected fault (a bug, not your input; the traceback "
                    f"is in {trace})")
    text = trace.read_text()
    assert text.startswith("Traceback") and "broken_invariant" in text and text.rstrip().endswith("injected fault")
    assert json.loads((out / "meta.json").read_text())["outcome"] == "failed: internal error: ValueError: injected fault"
