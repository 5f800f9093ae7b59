"""`teleop launch` is secured by default: its own authority and certificates, mutual TLS, access
rules; a client without the run's credentials gets nowhere; --insecure is an explicit, warned opt-out."""

import stat
import subprocess
import sys
from pathlib import Path

import pytest
import waits

from teleop.net import certs, transport
from teleop.net.linkfile import LinkFileError, read_link

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"


def _start(out: Path, *extra: str, duration: float = 30.0) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "teleop.apps.cli", "launch", str(TEST_B), "--duration",
                             str(duration), "--rerun", "off", "--out", str(out), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _link_of(out: Path, proc: subprocess.Popen):
    def link():
        try:
            return read_link(out)
        except LinkFileError:
            return None

    return waits.until(link, 60, "the launch writing link.json", procs=[proc])


def _netem_get(info, *creds: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "teleop.apps.cli", "netem", "get", "--run-id", info.run_id,
                           "--connect", info.endpoint, *creds], capture_output=True, text=True, timeout=60)


def test_a_default_launch_admits_only_its_own_certificates(tmp_path):
    out = tmp_path / "run"
    proc = _start(out)
    try:
        info = _link_of(out, proc)
        assert info.endpoint.startswith("tls/") and info.certs is not None
        staged = info.certs
        assert stat.S_IMODE(staged.stat().st_mode) == 0o700
        assert not (staged / "ca-key.pem").exists()    # nobody can issue for this run any more
        for key in staged.glob("*-key.pem"):
            assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
        assert stat.S_IMODE((staged.parent / "link.json").stat().st_mode) == 0o600
        # The run's own operator first: answered once the proxy is up, so the refusals below
        # are refusals of a proxy that is listening.
        own = waits.until(lambda: (p := _netem_get(info, "--secure", str(info.certs))).returncode == 0 and p,
                          30, "the run's own operator answered", poll_s=0.5, procs=[proc])
        assert "d2: " in own.stdout
        # No credentials at all: refused up front.
        none = _netem_get(info)
        assert none.returncode == 2 and "no credentials" in none.stderr and "Traceback" not in none.stderr
        # Plain tcp to the TLS endpoint: no session.
        port = info.endpoint.rsplit(":", 1)[1]
        with pytest.raises(transport.TransportError):
            transport.Link(transport.make_config("client", [f"tcp/127.0.0.1:{port}"], ()))
        # A valid certificate of another authority: refused by the TLS handshake.
        other = tmp_path / "other-ca"
        certs.create(other)
        foreign = _netem_get(info, "--secure", str(other))
        assert foreign.returncode != 0, foreign.stdout
        # The refusals did not take the proxy down: its own operator is still answered.
        assert _netem_get(info, "--secure", str(info.certs)).returncode == 0
        # A site identity of the run may not read the control plane either (access rules).
        site = _netem_get(info, "--secure", str(info.certs), "--identity", "leader")
        assert site.returncode == 1, site.stdout
    finally:
        proc.terminate()
        proc.wait(60)


def test_insecure_is_explicit_and_warned(tmp_path):
    proc = _start(tmp_path / "run", "--insecure", duration=1.0)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "teleop launch: warning: --insecure" in err
    assert read_link(tmp_path / "run").certs is None and not (tmp_path / "run" / "certs").exists()


@pytest.mark.parametrize("program", ["netem", "leader_site", "follower_site"])
def test_a_process_without_secure_or_insecure_is_refused(program, tmp_path):
    p = subprocess.run([sys.executable, "-m", program, "--scenario", str(TEST_B), "--run-id", "x",
                        "--out", str(tmp_path / "o")], capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--secure" in p.stderr and "--insecure" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o").exists()
