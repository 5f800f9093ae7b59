"""The site process's entry point: bad input is one line and exit status 2, before anything is written."""

from pathlib import Path

import pytest

from teleop.net import pacing, process
from teleop.site import loop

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
