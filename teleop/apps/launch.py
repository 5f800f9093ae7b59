"""`teleop launch`: start the proxy and both sites as processes, watch them, assemble the run.

The launcher starts every process the run needs (netem, which is also the Zenoh router, unless
--direct; then leader and follower), shows progress, stops them all on Ctrl-C or when any child
fails (naming it and its last words), and on success assembles the run from each process's own
outputs under DIR/leader, DIR/follower, DIR/netem (teleop/results/assemble.py: DIR/metrics.json,
DIR/trajectory.npz, the figures). Like every run directory, it is written whole or not at all
(teleop/results/outputs.staged); a failed run's outputs are kept in DIR.failed. Watching the
children is teleop/apps/supervisor.py's.
"""

from __future__ import annotations

import ipaddress
import os
import signal
import socket
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from teleop import recording
from teleop.apps.supervisor import LaunchFailure, Supervisor, say
from teleop.config import system
from teleop.errors import UserError
from teleop.net import pacing, security
from teleop.net.keys import IDENTITIES
from teleop.net.linkfile import write_link
from teleop.results import record, trajectory
from teleop.results.assemble import assemble, keep_as_parquet
from teleop.results.outputs import check_target, failed_path, staged

RUN_CERTS = "certs"       # DIR/certs: the run's own authority and certificates (secured by default)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def _signals_stop_the_run():
    """SIGTERM and SIGHUP (a `kill`, a closed terminal) stop the run as Ctrl-C does: the children
    are stopped and the staged outputs removed, then the program exits with 128 + the signal.
    The default action would end launch at once and orphan its children (each in its own
    session), which would then run to the end of their duration."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum, _frame):
        raise SystemExit(128 + signum)

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGTERM, signal.SIGHUP)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def run_certificates(certdir: Path, extra_sans: tuple[str, ...] = ()) -> Path:
    """A fresh authority and a certificate per process of one run in certdir (0700, keys 0600),
    each also naming extra_sans; the authority's key is deleted once they are issued: nobody can
    join the run later."""
    from teleop.net import certs

    certdir.mkdir(mode=0o700)
    certs.create(certdir, IDENTITIES, extra_sans=extra_sans)
    (certdir / security.TlsFiles.CA_KEY).unlink()
    return certdir


def _child_args(rs: system.RunSpec, scenario_path: Path, overrides: list[str], clock: str, run_id: str,
                certdir: Path | None, rt_priority: int | None) -> list[str]:
    """The arguments every child process takes (same flags, same meaning in each program);
    certdir None: plain tcp (--insecure). Their Rerun sink and record level: _plan."""
    common = ["--scenario", str(scenario_path), "--case", rs.case, "--scheme", rs.scheme, "--seed", str(rs.seed),
              "--duration", repr(rs.duration_s), "--run-id", run_id, "--clock", clock]
    for item in overrides:
        common += ["--set", item]
    common += ["--insecure"] if certdir is None else ["--secure", str(certdir)]
    if rt_priority is not None:
        common += ["--rt-priority", str(rt_priority)]
    return common


def _plan(endpoint: str, direct: bool, rerun: recording.RerunSink, level: str,
          console_bind: str = "127.0.0.1") -> list[tuple[str, list[str]]]:
    """(name, program arguments) of each child, in start order: the proxy (the router) first. Each
    records to `rerun`, the sites at the record level; the proxy's recording (one entry per
    message) only at the full level. console_bind: where the leader's console listens."""
    proxy_rerun = rerun if level == "full" else recording.RerunSink("off")
    plan = [] if direct else [("netem", ["-m", "netem", "--listen", endpoint, *proxy_rerun.argv()])]
    site_net = (["--direct", "--listen", endpoint, "--connect", endpoint] if direct else ["--connect", endpoint]) \
        + [*rerun.argv(), "--record", level]
    console = ["--console-bind", console_bind] if console_bind != "127.0.0.1" else []
    return plan + [("leader", ["-m", "leader_site"] + site_net + console), ("follower", ["-m", "follower_site"] + site_net)]


def launch(rs: system.RunSpec, scenario_path: Path, overrides: list[str], clock: str, out: Path, direct: bool,
           force: bool, run_id: str | None = None, progress: bool = True, secure: Path | None = None,
           port: int | None = None, rerun: recording.RerunSink = recording.RerunSink("save"),
           rt_priority: int | None = None, insecure: bool = False, keep_raw: bool = False,
           level: str = "full", console_bind: str = "127.0.0.1") -> dict:
    """Secured by default: a fresh authority and one certificate per process in DIR/certs (keys
    0600, directory 0700; the authority's key deleted once they are issued), every link mutual TLS
    with the router's access rules. secure: a certificate directory (teleop certs) to use instead;
    insecure: plain tcp, no authentication (the caller warns). DIR/link.json says how to reach the
    proxy (teleop/net/linkfile.py); it is printed at the start, with a `teleop netem set` line.
    port: the router's loopback port (default: a free one). rerun: the processes' Rerun sink;
    with save (the default) each writes DIR/<name>/recording.rrd and they are merged into
    DIR/recording.rrd. rt_priority: every process under SCHED_FIFO at this priority
    (teleop/net/pacing.py), refused before anything starts if the system would refuse it.
    keep_raw: keep the processes' raw outputs (their rows.f64, arrivals and timing, recordings and
    the proxy's CSV log) beside what was assembled from them (by default a completed run keeps one
    copy of each thing: trajectory.npz, recording.rrd, netem/messages.parquet,
    <site>/arrivals.parquet and timing.parquet). level: the record level (teleop/results/record.py:
    full, control or summary); at summary nothing is recorded for Rerun (--rerun is off), and what
    the level does not keep is removed once the run is assembled (keep_raw keeps it).
    console_bind: where the leader's operator console listens (teleop/operator/console.py): an
    address other machines can reach is warned of and served over TLS with the leader's
    certificate, which then names it too."""
    record.level(level)
    if level == "summary":
        rerun = recording.RerunSink("off")
    check_target(out, force)
    pacing.probe_priority(rt_priority)
    system.link(rs)
    run_id = run_id or f"run-{os.getpid()}-{time.time_ns() % 10**9}"
    if secure is not None and insecure:
        raise UserError("--secure and --insecure: choose one")
    from teleop.operator.console import check_bind

    reachable = check_bind(console_bind, rs.scenario.operator.source, secured=not insecure)
    if secure is not None:
        secure = Path(secure).resolve()
        for name in ("leader", "follower") if direct else ("netem", "leader", "follower"):
            security.secured(secure, name)  # a missing file is a user error, before anything starts
    endpoint = f"{'tcp' if insecure else 'tls'}/127.0.0.1:{port or free_port()}"
    t0 = time.perf_counter()
    stage = None
    try:
        with _signals_stop_the_run(), staged(out, force, keep_on=(LaunchFailure,)) as stage:
            sans = (console_bind,) if reachable and not ipaddress.ip_address(console_bind).is_unspecified else ()
            certdir = None if insecure else secure if secure is not None else run_certificates(stage / RUN_CERTS, sans)
            write_link(stage, run_id, endpoint, None if certdir is None else RUN_CERTS if secure is None else str(certdir))
            _announce(progress, run_id, endpoint, out, direct)
            if reachable:
                say(True, f"warning: the operator's console listens on {console_bind}, reachable from other "
                           "machines: whoever has its URL (and token) drives; TLS with the leader's certificate of "
                           f"{'the run' if secure is None else secure} (a browser trusts it once given its ca.pem)")
            common = _child_args(rs, scenario_path, overrides, clock, run_id, certdir, rt_priority)
            plan = _plan(endpoint, direct, recording.for_children(rerun), level, console_bind)
            sup = Supervisor(rs, clock, stage, common, plan, progress)
            try:
                sup.start()
                sup.watch()
            except LaunchFailure:
                sup.stop()
                _merge_recordings(stage, keep_parts=True)   # to see why
                raise
            except BaseException:
                sup.stop()
                raise
            metrics = assemble(stage, rs, clock, direct, sup.usage(), time.perf_counter() - t0, level)
            _merge_recordings(stage, keep_parts=keep_raw)
            if not keep_raw:
                for site in ("leader", "follower"):   # trajectory.npz holds them now (or the level keeps none)
                    (stage / site / "rows.f64").unlink(missing_ok=True)
                if level == "summary":   # metrics.json holds what they sum to
                    _remove_per_message(stage)
                for kept in keep_as_parquet(stage, direct):
                    print(f"launch: warning: {kept}", file=sys.stderr, flush=True)
    except LaunchFailure as exc:
        # A path a process named in the staging directory (a traceback) is now under failed_path.
        said = str(exc) if stage is None else str(exc).replace(str(stage), str(failed_path(out)))
        raise LaunchFailure(f"{said}; the processes' outputs are in {failed_path(out)}") from None
    return metrics


def _remove_per_message(stage: Path) -> None:
    """The per-message and per-tick records (the proxy's log, the sites' arrivals and timing),
    which metrics.json sums up."""
    from netem import messagelog
    from teleop.results import sitefiles

    for d in (d for d in stage.glob("netem*") if d.is_dir()):
        for _, part in messagelog.csv_parts(d):
            part.unlink()
        (d / messagelog.PARQUET).unlink(missing_ok=True)
    for site in sitefiles.SITES:
        for name in (*sitefiles.RAW.values(), *sitefiles.PARQUET.values()):
            (stage / site / name).unlink(missing_ok=True)


def _merge_recordings(stage: Path, keep_parts: bool) -> None:
    """The processes' recordings merged into DIR/recording.rrd; the parts removed unless
    keep_parts or the merge failed (a completed run keeps one copy of each thing; a failed run
    keeps everything: see LaunchFailure)."""
    parts = sorted(stage.glob(f"*/{recording.FILE_NAME}"))
    if recording.merge(parts, stage / recording.FILE_NAME) and not keep_parts:
        for part in parts:
            part.unlink()


def _announce(progress: bool, run_id: str, endpoint: str, out: Path, direct: bool) -> None:
    """At the start: the run id, the router endpoint and a ready-to-paste `teleop netem set` line."""
    if not progress:
        return
    if direct:
        say(True, f"run {run_id}, the leader listens on {endpoint} (direct: no proxy, no link to change)")
        return
    say(True, f"run {run_id}, router {endpoint}; change the link with:")
    print(f"  teleop netem set --run {out} --direction both 'constant:0.05;jitter=normal:sigma=0.005'",
          file=sys.stderr, flush=True)
