"""Security of the link: mutual TLS, access rules by certificate name, isolation between runs.

Real Zenoh sessions and processes on loopback, free ports. A denial shows as nothing arriving,
so every negative check has a positive control that runs the same code where it is allowed (and
could therefore fail), and waits with a timeout, never a bare sleep.
"""

from __future__ import annotations

import datetime
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import waits
import zenoh
from cryptography import x509
from cryptography.x509.oid import NameOID

from teleop.apps.cli import main
from teleop.apps.launch import free_port, launch
from teleop.config import scenario, system
from teleop.net import certs, wire
from teleop.net.keys import IDENTITIES, keys
from teleop.net.security import TlsFiles, access_control
from teleop.net.transport import Link, TransportError, make_config
from teleop.results import sitefiles
from teleop.runners import inprocess as runner

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"
RUN = "sec"
K = keys(RUN)
WAIT_S = 2.0      # bound for events that take milliseconds
QUIET_S = 0.5     # how long "nothing arrives" is watched after the positive control arrived
PERIOD_NS = 1_000_000


@pytest.fixture(scope="module")
def certdir(tmp_path_factory) -> Path:
    """The run's authority, its four identities, and "intruder": a valid certificate with no rights."""
    d = tmp_path_factory.mktemp("certs")
    certs.create(d, [*IDENTITIES, "intruder"])
    return d


@pytest.fixture(scope="module")
def foreign(tmp_path_factory) -> Path:
    """Another authority issuing the same names."""
    d = tmp_path_factory.mktemp("foreign")
    certs.create(d)
    return d


def tls_endpoint() -> str:
    return f"tls/127.0.0.1:{free_port()}"


def hub(certdir: Path, endpoint: str, identity: str = "netem") -> Link:
    """A secured router holding the run's access rules, as the proxy opens it."""
    return Link(make_config("router", listen=[endpoint], tls=TlsFiles.in_dir(certdir, identity),
                            access=access_control(K)))


def forged(run_id: str, seq: int, sender: str = "leader") -> bytes:
    """A well-formed, fresh state as the proxy would deliver it (release time stamped)."""
    t_ns = seq * PERIOD_NS
    return wire.encode(wire.StateMessage(run_id, sender, seq, t_ns, time.time_ns(), (0.3, -0.2), (1.0, 2.0),
                                         release_ns=t_ns))


def no_certificate(certdir: Path, endpoint: str) -> zenoh.Config:
    """A TLS client that trusts the run's authority but presents no certificate."""
    conf = make_config("client", connect=[endpoint], tls=TlsFiles.in_dir(certdir, "leader"))
    conf.insert_json5("transport/link/tls/enable_mtls", "false")
    conf.insert_json5("transport/link/tls/connect_certificate", "null")
    conf.insert_json5("transport/link/tls/connect_private_key", "null")
    return conf


# Certificates.

def test_certs_issue_one_identity_per_name_under_one_authority(tmp_path, capsys):
    d = tmp_path / "c"
    assert main(["certs", str(d), "--names", "leader", "netem", "--days", "30", "--san", "proxy.lab"]) == 0
    assert "leader.pem: CN=leader" in capsys.readouterr().out
    ca = x509.load_pem_x509_certificate((d / "ca.pem").read_bytes())
    for name in ("leader", "netem"):
        files = TlsFiles.in_dir(d, name).check()
        cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
        cert.verify_directly_issued_by(ca)
        assert cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == name
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert set(sans.get_values_for_type(x509.DNSName)) == {name, "localhost", "proxy.lab"}
        assert [str(ip) for ip in sans.get_values_for_type(x509.IPAddress)] == ["127.0.0.1"]
        assert cert.not_valid_after_utc - cert.not_valid_before_utc <= datetime.timedelta(days=30, minutes=5)
        assert files.key.stat().st_mode & 0o077 == 0, "a private key readable by others"
    assert (d / "ca-key.pem").stat().st_mode & 0o077 == 0
    # Rotation: reissuing keeps the authority (nothing to redistribute); --new-ca replaces it.
    ca_pem, leader_pem = (d / "ca.pem").read_bytes(), (d / "leader.pem").read_bytes()
    certs.create(d, ["leader"])
    assert (d / "ca.pem").read_bytes() == ca_pem and (d / "leader.pem").read_bytes() != leader_pem
    certs.create(d, ["leader"], new_ca=True)
    assert (d / "ca.pem").read_bytes() != ca_pem
    (d / "ca-key.pem").unlink()
    assert main(["certs", str(d)]) == 2 and "ca-key.pem is missing" in capsys.readouterr().err
    (d / "netem-key.pem").unlink()
    with pytest.raises(ValueError, match="netem-key.pem"):
        TlsFiles.in_dir(d, "netem").check()


# Authentication: only certificates of the run's authority open a session, both ways.

def test_a_session_needs_a_certificate_of_the_run_authority(certdir, foreign):
    ep = tls_endpoint()
    with hub(certdir, ep):
        with Link(make_config("client", connect=[ep], tls=TlsFiles.in_dir(certdir, "leader"))):
            pass  # the positive control: a valid identity opens
        with pytest.raises(TransportError):
            Link(no_certificate(certdir, ep))
        other_authority = TlsFiles("leader", certdir / "ca.pem", foreign / "leader.pem", foreign / "leader-key.pem")
        with pytest.raises(TransportError):
            Link(make_config("client", connect=[ep], tls=other_authority))
        with pytest.raises(TransportError):  # plain tcp to the TLS port
            Link(make_config("client", connect=[ep.replace("tls/", "tcp/")]))
    ep = tls_endpoint()
    with hub(foreign, ep):  # a router the sites' authority did not certify: the client refuses it
        with pytest.raises(TransportError):
            Link(make_config("client", connect=[ep], tls=TlsFiles.in_dir(certdir, "leader")))


def test_a_secured_router_refuses_plain_tcp_and_needs_access_rules(certdir):
    with pytest.raises(ValueError, match="access rules"):
        make_config("router", listen=[tls_endpoint()], tls=TlsFiles.in_dir(certdir, "netem"))
    with pytest.raises(ValueError, match="tls/HOST:PORT"):
        make_config("client", connect=["udp/127.0.0.1:7447"], tls=TlsFiles.in_dir(certdir, "leader"))
    conf = make_config("client", connect=["tcp/netem:7447"], tls=TlsFiles.in_dir(certdir, "leader"))
    assert json.loads(conf.get_json("connect/endpoints")) == ["tls/netem:7447"]
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]


# Authorisation: only the proxy delivers states.

def _intrude(conf: zenoh.Config, n: int) -> None:
    """Publish n forged states on the follower's inbound key, both as a declared publisher and as
    bare session puts (which a client sends to its router whatever it knows of subscribers)."""
    with zenoh.open(conf) as session:
        publisher = session.declare_publisher(K.delivered("follower"))
        for seq in range(n):
            session.put(K.delivered("follower"), forged(RUN, 2 * seq))
            publisher.put(forged(RUN, 2 * seq + 1))


def test_the_intruders_code_reaches_the_follower_where_nothing_forbids_it():
    """Positive control of the next test: the same intruder against an unsecured router."""
    ep = f"tcp/127.0.0.1:{free_port()}"
    with Link(make_config("router", listen=[ep])):
        with Link(make_config("client", connect=[ep])) as follower:
            inbox = follower.subscribe(K.delivered("follower"))
            _intrude(make_config("client", connect=[ep]), 50)
            assert inbox.wait_for(lambda: inbox.received >= 100, WAIT_S), inbox.received


@pytest.mark.parametrize("identity", ["leader", "operator", "intruder"])
def test_only_the_proxy_publishes_on_the_followers_inbound_key(certdir, identity):
    ep = tls_endpoint()
    with hub(certdir, ep) as proxy:
        delivered = proxy.publisher(K.delivered("follower"))
        with Link(make_config("client", connect=[ep], tls=TlsFiles.in_dir(certdir, "follower"))) as follower:
            inbox = follower.subscribe(K.delivered("follower"))
            assert delivered.wait_matched(WAIT_S)
            _intrude(make_config("client", connect=[ep], tls=TlsFiles.in_dir(certdir, identity)), 50)
            delivered.put(b"from the proxy")  # what the follower may receive
            assert inbox.wait_for(lambda: inbox.received >= 1, WAIT_S)
            assert not inbox.wait_for(lambda: inbox.received > 1, QUIET_S)
            assert [item.payload for item in inbox.drain()] == [b"from the proxy"]


def _flood(conf: zenoh.Config, port: int, run_id: str, stop: threading.Event, report: dict, name: str) -> None:
    """Until `stop`: forged fresh states on both sites' inbound keys and on the other site's raw key."""
    k = keys(run_id)
    # Once the router's port accepts (polled every 0.1 s; a client that finds no router retries up
    # to 1 s apart, transport.make_config).
    waits.wait_listening(port)
    targets = [(k.delivered("follower"), "leader"), (k.delivered("leader"), "follower"), (k.raw("leader"), "leader")]
    with zenoh.open(conf) as session:
        report[name] = {"first_put_ns": time.time_ns(), "puts": 0}
        seq = 0
        while not stop.is_set():
            for key, sender in targets:
                session.put(key, forged(run_id, seq, sender))
            report[name]["puts"] += 1
            seq += 1
            stop.wait(0.001)


def test_secured_lockstep_run_with_intruders_equals_in_process(tmp_path, certdir, same_trajectory):
    """Three valid identities that are not the proxy flood the run with fresh forged states for its
    whole length; the run still equals the in-process one, bit for bit, and no site ever
    received one of them (none rejected, none stale). The proxy logs the denials."""
    path = SCENARIOS / "test_b.toml"
    # A lockstep run goes ~6x faster than real time: 10 s were over before the floods' sessions
    # were up on a loaded host (CI); 40 s give them seconds (test_hostile.INTRUDED_RUN_S).
    rs = system.spec(scenario.load(path), "s2", "B", 1, 40.0)
    run_id, port = "sec-intruded", free_port()
    stop, report = threading.Event(), {}
    floods = [threading.Thread(target=_flood, args=(make_config("client", connect=[f"tls/127.0.0.1:{port}"],
                                                                connect_timeout_ms=60_000,
                                                                tls=TlsFiles.in_dir(certdir, name)),
                                                    port, run_id, stop, report, name))
              for name in ("leader", "operator", "intruder")]
    for t in floods:
        t.start()
    try:
        m = launch(rs, path, [], "lockstep", tmp_path / "run", direct=False, force=False, run_id=run_id,
                   progress=False, secure=certdir, port=port)
    finally:
        stop.set()
        for t in floods:
            t.join(30)
    run = tmp_path / "run"
    last_arrival = int(sitefiles.arrivals(run / "follower")[:, 2].max())
    for name in ("leader", "operator", "intruder"):
        flood = report.get(name, {"puts": 0, "first_put_ns": None})  # absent: it never opened a session
        assert flood["puts"] > 100 and flood["first_put_ns"] < last_arrival, (name, flood)
    same_trajectory(dict(np.load(run / "trajectory.npz")), runner.simulate(rs).trajectory)
    for site in ("leader", "follower"):
        meta = json.loads((run / site / "meta.json").read_text())
        assert meta["rejected"] == 0 and meta["stale"] == 0, meta
    assert m["link"]["d2"]["sent"] == rs.n_ticks
    log = (run / "netem" / "stderr.log").read_text()
    assert "Common Name: intruder" in log and "Msg intercepted!" in log


def test_only_the_operator_changes_the_profile_and_the_proxy_logs_denials(tmp_path, certdir, capsys):
    port, run_id = free_port(), "sec-control"
    err = tmp_path / "netem.stderr"
    with open(err, "wb") as fh:
        proxy = subprocess.Popen([sys.executable, "-m", "netem", "--scenario", str(SCENARIOS / "test_b.toml"),
                                  "--case", "s2", "--run-id", run_id, "--listen", f"tcp/127.0.0.1:{port}",
                                  "--out", str(tmp_path / "netem"), "--secure", str(certdir)], stderr=fh)
    args = ["--run-id", run_id, "--connect", f"tcp/127.0.0.1:{port}", "--secure", str(certdir)]
    try:
        deadline = time.monotonic() + 60
        while main(["netem", "get", *args]) != 0:  # the operator may read; retried until the proxy is up
            assert proxy.poll() is None and time.monotonic() < deadline, err.read_text()
        assert "d2: " in capsys.readouterr().out
        for identity in ("leader", "intruder"):
            assert main(["netem", "set", "constant:0.2", "--direction", "d2", "--identity", identity, *args]) == 1
            assert "answers the operator identity only" in capsys.readouterr().err
        assert main(["netem", "get", *args]) == 0
        assert "d2: constant:0.2" not in capsys.readouterr().out, "a site changed the profile"
        assert main(["netem", "set", "constant:0.2", "--direction", "d2", *args]) == 0
        out = capsys.readouterr().out
        assert "d2: constant:0.2" in out and "epoch 1" in out
        with pytest.raises(TransportError):
            Link(no_certificate(certdir, f"tls/127.0.0.1:{port}"))
    finally:
        proxy.terminate()
        proxy.wait(10)
    log = err.read_text()
    assert "Common Name: intruder" in log and "Msg intercepted!" in log  # the denied queries
    assert "peer sent no certificates" in log  # the refused handshake, with its reason


# Isolation between runs.

def _stray(endpoint: str, run_id: str, other_run: str, stop: threading.Event, report: dict) -> None:
    """Until `stop`: states of `other_run` put on run `run_id`'s follower inbound key, from the
    moment its proxy listens (a session opened before would back off and connect after a short
    lockstep run is over). What it met goes to report["error"]."""
    k = keys(run_id)
    report["puts"] = 0
    try:
        waits.wait_listening(int(endpoint.rsplit(":", 1)[1]))
        with zenoh.open(make_config("client", connect=[endpoint], connect_timeout_ms=60_000)) as session:
            while not stop.is_set():
                session.put(k.delivered("follower"), forged(other_run, report["puts"]))
                report["puts"] += 1
                stop.wait(0.001)
    except BaseException as exc:   # said by the test's assertion
        report["error"] = repr(exc)


def test_two_lockstep_runs_side_by_side_equal_their_twins(tmp_path, same_trajectory):
    """Two runs at once on one machine (each launch its own free port and run id) do not interfere,
    and a stray message of run a put into run b's follower key is rejected and counted."""
    path = SCENARIOS / "test_b.toml"
    sc = scenario.load(path)
    specs = {"a": system.spec(sc, "s2", "B", 1, 10.0), "b": system.spec(sc, "s1", "A", 2, 10.0)}
    port_b = free_port()
    results: dict[str, object] = {}

    def run(name: str) -> None:
        try:
            results[name] = launch(specs[name], path, [], "lockstep", tmp_path / name, direct=False, force=False,
                                   run_id=f"side-{name}", progress=False, port=port_b if name == "b" else None,
                                   insecure=True)   # plain tcp: the stray below needs no certificate
        except BaseException as exc:  # reported below, in the test's thread
            results[name] = exc

    stop, report = threading.Event(), {}
    stray = threading.Thread(target=_stray, args=(f"tcp/127.0.0.1:{port_b}", "side-b", "side-a", stop, report))
    threads = [threading.Thread(target=run, args=(name,)) for name in specs]
    for t in (stray, *threads):
        t.start()
    for t in threads:
        t.join(300)
    stop.set()
    stray.join(30)
    for name, rs in specs.items():
        assert isinstance(results.get(name), dict), results.get(name)
        same_trajectory(dict(np.load(tmp_path / name / "trajectory.npz")), runner.simulate(rs).trajectory)
    meta = json.loads((tmp_path / "b" / "follower" / "meta.json").read_text())
    assert report["puts"] > 100 and meta["rejected_by_reason"]["run_id"] > 0, (report, meta)
    assert json.loads((tmp_path / "a" / "follower" / "meta.json").read_text())["rejected"] == 0


def test_secured_direct_mode_equals_in_process(tmp_path, certdir, same_trajectory):
    """--direct --secure: the leader is the router and holds the access rules."""
    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s0", "B", 1, 3.0)
    launch(rs, path, [], "lockstep", tmp_path / "run", direct=True, force=False, progress=False, secure=certdir)
    same_trajectory(dict(np.load(tmp_path / "run" / "trajectory.npz")), runner.simulate(rs).trajectory)
