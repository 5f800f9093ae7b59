"""The health checks of the deployed processes: a listening proxy, a ticking site."""

import json
import os
import socket
import subprocess
import sys

import pytest

from teleop.apps import health


def test_a_listening_socket_is_seen_and_a_closed_one_is_not():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert port in health.listening_ports()
        assert health.check_proxy(f"tcp/0.0.0.0:{port}")[0]
    assert not health.check_proxy(f"tcp/0.0.0.0:{port}")[0]


def test_listening_ports_reads_tcp_and_tcp6_and_only_the_listen_state(tmp_path):
    header = "  sl  local_address rem_address   st tx_queue rx_queue tr tm->when retrnsmt   uid  timeout inode\n"
    (tmp_path / "tcp").write_text(header
                                  + "   0: 00000000:1D17 00000000:0000 0A 00000000:00000000 00:00000000 00000000  0 0 1\n"
                                  + "   1: 0100007F:9C40 0100007F:1D17 01 00000000:00000000 00:00000000 00000000  0 0 2\n")
    (tmp_path / "tcp6").write_text(header + "   0: 00000000000000000000000000000000:1F90 "
                                   "00000000000000000000000000000000:0000 0A 0:0 0:0 0 0 0 3\n")
    assert health.listening_ports(tmp_path) == {7447, 8080}


@pytest.mark.parametrize("endpoint, port", [("tcp/0.0.0.0:7447", 7447), ("tls/[::]:7448", 7448),
                                            ("tcp/netem:7447#iface=eth0", 7447)])
def test_endpoint_port(endpoint, port):
    assert health.endpoint_port(endpoint) == port


def test_endpoint_without_port_is_an_error():
    with pytest.raises(ValueError, match="no port"):
        health.endpoint_port("tcp/netem")


def test_a_site_is_healthy_only_while_its_record_grows(tmp_path):
    ok, why = health.check_site("leader", tmp_path)
    assert not ok and "not started" in why
    rows = tmp_path / "rows.f64"
    rows.write_bytes(b"")
    assert not health.check_site("leader", tmp_path)[0]  # joining: nothing recorded yet
    rows.write_bytes(b"\0" * 8000)
    mtime = rows.stat().st_mtime
    assert health.check_site("leader", tmp_path, stale_s=3.0, now_s=mtime + 1.0)[0]
    ok, why = health.check_site("leader", tmp_path, stale_s=3.0, now_s=mtime + 5.0)
    assert not ok and "stalled" in why


@pytest.mark.parametrize("outcome, healthy", [("completed", True), ("terminated", False),
                                             ("failed: leader, netem never came up", False)])
def test_a_finished_site_reports_its_outcome(tmp_path, outcome, healthy):
    (tmp_path / "meta.json").write_text(json.dumps({"outcome": outcome, "rows": 10}))
    assert health.check_site("follower", tmp_path)[0] is healthy


def test_the_command_is_cheap_and_says_why(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "unused")}
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", "teleop.apps.health", "leader", "--out", str(tmp_path)],
                          capture_output=True, text=True, env=env)
    assert proc.returncode == 1 and proc.stdout.startswith("unhealthy: leader has not started")
    imported = {line.split("|")[-1].strip() for line in proc.stderr.splitlines() if "|" in line}
    assert not imported & {"numba", "zenoh", "numpy"}, imported & {"numba", "zenoh", "numpy"}
