"""A `teleop launch` stopped by a signal (kill, a closed terminal) takes its processes with it:
they run in their own sessions, so nothing else would stop them before the end of their duration."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from teleop.net.linkfile import LinkFileError, read_link

TEST_B = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_stops_the_children_and_leaves_no_half_run(sig, tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "teleop.apps.cli", "launch", str(TEST_B), "--duration", "600",
                             "--rerun", "off", "--insecure", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 90
    children = []
    try:
        while len(children) < 3:   # the proxy and both sites are up
            assert proc.poll() is None, proc.stderr.read()
            assert time.monotonic() < deadline, "the launch never started its processes"
            children = psutil.Process(proc.pid).children()
            time.sleep(0.2)
        proc.send_signal(sig)
        assert proc.wait(60) == 128 + sig
        gone, alive = psutil.wait_procs(children, timeout=10)
        assert not alive, [c.cmdline()[:3] for c in alive]
    finally:   # a failure here must not leave a 600 s run behind
        for c in children:
            try:
                c.kill()
            except psutil.NoSuchProcess:
                pass
    assert not out.exists() and not list(tmp_path.glob(".run*")), list(tmp_path.iterdir())
    with pytest.raises(LinkFileError):
        read_link(out)


def test_the_launcher_alerts_when_a_bridge_ends_in_a_safe_stop(tmp_path, capsys):
    """A link that times out while bridging goes bridging -> safe_stop: the launcher prints it,
    with the operator's alert, though it counts brief bridges without printing them."""
    from teleop.apps.supervisor import EventTail

    for site in ("leader", "follower"):
        (tmp_path / site).mkdir()
    events = [{"t": 1.0, "from": "ok", "to": "bridging", "reason": "late"},
              {"t": 1.1, "from": "bridging", "to": "ok", "reason": "fresh"},
              {"t": 2.0, "from": "ok", "to": "bridging", "reason": "late"},
              {"t": 2.5, "from": "bridging", "to": "safe_stop", "reason": "timeout"}]
    (tmp_path / "leader" / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    tail = EventTail(tmp_path, echo=True)
    tail.poll()
    err = capsys.readouterr().err
    assert tail.bridges["leader"] == 2 and tail.state("leader") == "safe_stop"
    assert err.count("launch: ") == 1 and "leader: link bridging -> safe_stop (timeout)" in err and "ALERT" in err, err
