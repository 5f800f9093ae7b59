"""`teleop launch`: start the proxy and both sites as processes, watch them, assemble the run.

The launcher starts every process the run needs (netem, which is also the Zenoh router, unless
--direct; then leader and follower), shows progress, stops them all on Ctrl-C or when any child
fails (naming it and its last words), and on success assembles the run from each process's own
outputs under DIR/leader, DIR/follower, DIR/netem (teleop/results/assemble.py: DIR/metrics.json,
DIR/trajectory.npz, the figures). Like every run directory, it is written whole or not at all
(teleop/results/outputs.staged); a failed run's outputs are kept in DIR.failed.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from teleop import recording
from teleop.config import system
from teleop.errors import RunFailure, UserError
from teleop.net import pacing, security
from teleop.net.keys import IDENTITIES
from teleop.net.linkfile import write_link
from teleop.results import record, trajectory
from teleop.results.assemble import assemble, keep_as_parquet
from teleop.results.outputs import check_target, failed_path, staged

RUN_CERTS = "certs"       # DIR/certs: the run's own authority and certificates (secured by default)
STOP_GRACE_S = 5.0
NETEM_RESTARTS = 3       # real time: a proxy that dies is restarted this often (the sites stop safely meanwhile)
# What a process's meta.json says its bounded queues refused (teleop/site/loop.py, netem/proxy.py).
REFUSED_KEYS = ("overflows", "rate_limited", "inbound_overflows", "status_overflows")
SETTLE_S = 1.5           # after a survivor's safe stop, time for the robot to come to rest before it is stopped


def _say(echo: bool, text: str) -> None:
    if echo:
        sys.stderr.write(f"\r\033[K" if sys.stderr.isatty() else "")
        print(f"launch: {text}", file=sys.stderr, flush=True)


class EventTail:
    """Follows the sites' DIR/<site>/events.jsonl as they grow: prints each link-state change
    (alerts included) and remembers each site's last state."""

    def __init__(self, stage: Path, echo: bool):
        self.stage, self.echo = stage, echo
        self.offsets = {"leader": 0, "follower": 0}
        self.last: dict[str, dict] = {}
        self.bridges = {"leader": 0, "follower": 0}

    def poll(self) -> None:
        for site, offset in self.offsets.items():
            path = self.stage / site / "events.jsonl"
            try:
                with open(path, "rb") as fh:
                    fh.seek(offset)
                    chunk = fh.read()
            except OSError:
                continue
            complete = chunk[:chunk.rfind(b"\n") + 1]
            self.offsets[site] = offset + len(complete)
            for line in complete.decode().splitlines():
                e = json.loads(line)
                self.last[site] = e
                if e["to"] == "bridging" or (e["from"] == "bridging" and e["to"] == "ok"):
                    self.bridges[site] += e["to"] == "bridging"
                    continue  # brief and frequent: counted, not printed (a bridge that ends in a stop is)
                alert = "  ALERT: the follower is out of reach" if site == "leader" and e["to"] == "safe_stop" else ""
                _say(self.echo, f"t = {e['t']:7.3f} s  {site}: link {e['from']} -> {e['to']} ({e['reason']}){alert}")

    def state(self, site: str) -> str:
        return self.last[site]["to"] if site in self.last else "ok"

    def describe(self, site: str) -> str:
        e = self.last.get(site)
        return f"{site}: link {e['to']} since t = {e['t']:.3f} s ({e['reason']})" if e else f"{site}: link ok"


def _await_safe_stop(children: list[Child], survivors: list[Child], events: EventTail, rs: system.RunSpec) -> None:
    """Let the surviving sites bring their side to a safe stop (and the robot to rest) before
    they are stopped: a peer that died must not leave the robot running."""
    sv = rs.scenario.supervision
    deadline = time.monotonic() + sv.stop_after_s + 2.0
    settled_at = None
    while time.monotonic() < deadline and any(s.poll() is None for s in survivors):
        events.poll()
        if settled_at is None and all(events.state(s.name) == "safe_stop" for s in survivors):
            settled_at = time.monotonic() + SETTLE_S
            deadline = settled_at
        time.sleep(0.05)


class LaunchFailure(RunFailure):
    """A child failed for good (or a site ended other than completed); its outputs are kept in
    DIR.failed."""


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    stderr_path: Path
    status: int | None = None
    cpu_s: float = 0.0
    max_rss_mb: float = 0.0

    def poll(self) -> int | None:
        if self.status is None:
            self._read_peak_rss()
            pid, status, usage = os.wait4(self.proc.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(status)
                self.proc.returncode = self.status
                self.cpu_s = usage.ru_utime + usage.ru_stime
        return self.status

    def _read_peak_rss(self) -> None:
        """The child's own peak resident memory, VmHWM of /proc/PID/status (polled while it runs).
        Not wait4's ru_maxrss: Linux carries that across fork and exec, so it is never less than
        the launcher's own size at the fork, whatever the child did."""
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    self.max_rss_mb = max(self.max_rss_mb, int(line.split()[1]) / 1024.0)
                    return
        except (OSError, ValueError):
            pass

    def meta(self) -> dict:
        """What the process wrote of its end (its meta.json); empty if it wrote none (killed, or
        not yet finished)."""
        try:
            meta = json.loads((self.stderr_path.parent / "meta.json").read_text())
        except (OSError, ValueError):
            return {}
        return meta if isinstance(meta, dict) else {}

    def outcome(self) -> str | None:
        """How the process said it ended: completed, terminated or failed: REASON; None if it did not say."""
        return self.meta().get("outcome")

    def report(self) -> dict:
        """metrics.json's entry of the process: exit status, CPU seconds, peak resident memory,
        outcome and what its bounded queues refused (REFUSED_KEYS of its meta.json)."""
        meta = self.meta()
        return {"exit": self.status, "cpu_s": self.cpu_s, "max_rss_mb": self.max_rss_mb, "outcome": meta.get("outcome"),
                "refused": {k: meta[k] for k in REFUSED_KEYS if k in meta}}

    def last_words(self) -> str:
        try:
            lines = [ln for ln in self.stderr_path.read_text(errors="replace").splitlines() if ln.strip()]
        except OSError:
            return ""
        return lines[-1] if lines else ""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _stop(children: list[Child]) -> None:
    for c in children:
        if c.poll() is None:
            c.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + STOP_GRACE_S
    while time.monotonic() < deadline and any(c.poll() is None for c in children):
        time.sleep(0.02)
    for c in children:
        if c.poll() is None:
            c.proc.kill()
            while c.poll() is None:
                time.sleep(0.01)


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


def run_certificates(certdir: Path) -> Path:
    """A fresh authority and a certificate per process of one run in certdir (0700, keys 0600);
    the authority's key is deleted once they are issued: nobody can join the run later."""
    from teleop.net import certs

    certdir.mkdir(mode=0o700)
    certs.create(certdir, IDENTITIES)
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


def _plan(endpoint: str, direct: bool, rerun: recording.RerunSink, level: str) -> list[tuple[str, list[str]]]:
    """(name, program arguments) of each child, in start order: the proxy (the router) first. Each
    records to `rerun`, the sites at the record level; the proxy's recording (one entry per
    message) only at the full level."""
    proxy_rerun = rerun if level == "full" else recording.RerunSink("off")
    plan = [] if direct else [("netem", ["-m", "netem", "--listen", endpoint, *proxy_rerun.argv()])]
    site_net = (["--direct", "--listen", endpoint, "--connect", endpoint] if direct else ["--connect", endpoint]) \
        + [*rerun.argv(), "--record", level]
    return plan + [("leader", ["-m", "leader_site"] + site_net), ("follower", ["-m", "follower_site"] + site_net)]


class _Supervisor:
    """The children of one run: started, watched until the sites finish or one fails, stopped."""

    def __init__(self, rs: system.RunSpec, clock: str, stage: Path, common: list[str], plan, progress: bool):
        self.rs, self.clock, self.stage, self.common, self.plan, self.progress = rs, clock, stage, common, plan, progress
        self.children: list[Child] = []
        self.retired: list[Child] = []   # proxies that died and were restarted
        self.events = EventTail(stage, echo=progress)

    def spawn(self, name: str, args: list[str], out_dir: Path) -> Child:
        out_dir.mkdir()
        err = out_dir / "stderr.log"
        with open(err, "wb") as fh:
            proc = subprocess.Popen([sys.executable, *args, *self.common, "--out", str(out_dir)],
                                    stdout=subprocess.DEVNULL, stderr=fh, start_new_session=True)
        return Child(name, proc, err)

    def start(self) -> None:
        for name, args in self.plan:
            self.children.append(self.spawn(name, args, self.stage / name))

    def _restart_proxy(self) -> bool:
        """Real time: a proxy that died while both sites run is restarted (they stop safely on their
        own while it is gone; a new proxy lets them recover). Whether it was."""
        sites = [c for c in self.children if c.name != "netem"]
        proxy = next((c for c in self.children if c.name == "netem"), None)
        if (proxy is None or proxy.status in (None, 0) or self.clock != "realtime"
                or len(self.retired) >= NETEM_RESTARTS or not all(c.status is None for c in sites)):
            return False
        _say(self.progress, f"netem exited with status {proxy.status}"
             + (f" ({proxy.last_words()})" if proxy.last_words() else "")
             + f"; the sites stop safely; restarting it ({len(self.retired) + 1} of {NETEM_RESTARTS})")
        self.retired.append(proxy)
        self.children[self.children.index(proxy)] = self.spawn("netem", self.plan[0][1],
                                                               self.stage / f"netem-{len(self.retired)}")
        return True

    def _fail(self, c: Child) -> None:
        # What it said of its end: its outcome (a bug's names its traceback file), else its last line.
        outcome = c.outcome()
        words = c.last_words() if outcome is None or "internal error" in outcome else outcome
        survivors = [s for s in self.children if s.name != "netem" and s.status is None]
        _await_safe_stop(self.children, survivors, self.events, self.rs)
        _stop(self.children)
        states = "; ".join(self.events.describe(s.name) for s in survivors)
        raise LaunchFailure(f"{c.name} exited with status {c.status}" + (f": {words}" if words else "")
                            + (f"; {states}" if states else "") + "; stopped the others")

    def watch(self) -> None:
        """Until both sites exited 0 (then the proxy is given a moment to exit by itself and stopped);
        raises LaunchFailure when a child fails for good."""
        rs = self.rs
        rows_path = self.stage / "follower" / "rows.f64"
        row_bytes = trajectory.width(rs.laws, "follower") * 8
        console_url, console_told = self.stage / "leader" / "console.url", False
        while True:
            for c in self.children:
                c.poll()
            self.events.poll()
            if not console_told and console_url.exists():   # the leader serves the operator's console
                console_told = True
                _say(self.progress, f"the operator's console: {console_url.read_text().strip()}")
            if self._restart_proxy():
                continue
            failed = [c for c in self.children if c.status not in (None, 0)]
            if failed:
                self._fail(failed[0])
            if all(c.status == 0 for c in self.children if c.name != "netem"):
                deadline = time.monotonic() + STOP_GRACE_S
                while time.monotonic() < deadline and any(c.poll() is None for c in self.children):
                    time.sleep(0.02)
                _stop(self.children)
                self.events.poll()
                # A site exits 0 only once its meta.json says completed (teleop.site.loop.run): one
                # that says otherwise is not called complete.
                for c in self.children:
                    if c.name != "netem" and c.outcome() != "completed":
                        raise LaunchFailure(f"{c.name} exited with status 0 but says it ended {c.outcome()!r}")
                break
            if self.progress and sys.stderr.isatty() and rows_path.exists():
                t_sim = rows_path.stat().st_size / row_bytes * rs.period_ns * 1e-9
                sys.stderr.write(f"\r  {self.clock}: t = {t_sim:6.1f} / {rs.duration_s:g} s")
                sys.stderr.flush()
            time.sleep(0.1)
        if self.progress and sys.stderr.isatty():
            sys.stderr.write("\n")

    def usage(self) -> dict[str, dict]:
        usage = {c.name: c.report() for c in self.children}
        if self.retired:
            usage["netem"]["restarts"] = [c.report() for c in self.retired]
        return usage


def launch(rs: system.RunSpec, scenario_path: Path, overrides: list[str], clock: str, out: Path, direct: bool,
           force: bool, run_id: str | None = None, progress: bool = True, secure: Path | None = None,
           port: int | None = None, rerun: recording.RerunSink = recording.RerunSink("save"),
           rt_priority: int | None = None, insecure: bool = False, keep_raw: bool = False,
           level: str = "full") -> dict:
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
    the level does not keep is removed once the run is assembled (keep_raw keeps it)."""
    record.level(level)
    if level == "summary":
        rerun = recording.RerunSink("off")
    check_target(out, force)
    pacing.probe_priority(rt_priority)
    system.link(rs)
    run_id = run_id or f"run-{os.getpid()}-{time.time_ns() % 10**9}"
    if secure is not None and insecure:
        raise UserError("--secure and --insecure: choose one")
    if secure is not None:
        secure = Path(secure).resolve()
        for name in ("leader", "follower") if direct else ("netem", "leader", "follower"):
            security.secured(secure, name)  # a missing file is a user error, before anything starts
    endpoint = f"{'tcp' if insecure else 'tls'}/127.0.0.1:{port or free_port()}"
    t0 = time.perf_counter()
    stage = None
    try:
        with _signals_stop_the_run(), staged(out, force, keep_on=(LaunchFailure,)) as stage:
            certdir = None if insecure else secure if secure is not None else run_certificates(stage / RUN_CERTS)
            write_link(stage, run_id, endpoint, None if certdir is None else RUN_CERTS if secure is None else str(certdir))
            _announce(progress, run_id, endpoint, out, direct)
            common = _child_args(rs, scenario_path, overrides, clock, run_id, certdir, rt_priority)
            sup = _Supervisor(rs, clock, stage, common, _plan(endpoint, direct, recording.for_children(rerun), level), progress)
            try:
                sup.start()
                sup.watch()
            except LaunchFailure:
                _stop(sup.children)
                _merge_recordings(stage, keep_parts=True)   # to see why
                raise
            except BaseException:
                _stop(sup.children)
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
        _say(True, f"run {run_id}, the leader listens on {endpoint} (direct: no proxy, no link to change)")
        return
    _say(True, f"run {run_id}, router {endpoint}; change the link with:")
    print(f"  teleop netem set --run {out} --direction both 'constant:0.05;jitter=normal:sigma=0.005'",
          file=sys.stderr, flush=True)
