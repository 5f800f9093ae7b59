"""The children of one launch (the proxy and the two sites, each a process): started, watched
until the sites finish or one fails for good, stopped. A proxy that dies in real time is started
again; a site that fails leaves its peer the time to bring the robot to a safe stop first; the
sites' link-state changes are followed and printed as they happen."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from teleop.config import system
from teleop.errors import RunFailure
from teleop.results import trajectory

STOP_GRACE_S = 5.0
NETEM_RESTARTS = 3       # real time: a proxy that dies is restarted this often (the sites stop safely meanwhile)
# What a process's meta.json says its bounded queues refused (teleop/site/loop.py, netem/proxy.py).
REFUSED_KEYS = ("overflows", "rate_limited", "inbound_overflows", "status_overflows")
SETTLE_S = 1.5           # after a survivor's safe stop, time for the robot to come to rest before it is stopped


def say(echo: bool, text: str) -> None:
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
                say(self.echo, f"t = {e['t']:7.3f} s  {site}: link {e['from']} -> {e['to']} ({e['reason']}){alert}")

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


def stop_all(children: list[Child]) -> None:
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


class Supervisor:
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
        say(self.progress, f"netem exited with status {proxy.status}"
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
        stop_all(self.children)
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
                say(self.progress, f"the operator's console: {console_url.read_text().strip()}")
            if self._restart_proxy():
                continue
            failed = [c for c in self.children if c.status not in (None, 0)]
            if failed:
                self._fail(failed[0])
            if all(c.status == 0 for c in self.children if c.name != "netem"):
                deadline = time.monotonic() + STOP_GRACE_S
                while time.monotonic() < deadline and any(c.poll() is None for c in self.children):
                    time.sleep(0.02)
                stop_all(self.children)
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

    def stop(self) -> None:
        """Every child stopped: SIGTERM, and SIGKILL after STOP_GRACE_S."""
        stop_all(self.children)

    def usage(self) -> dict[str, dict]:
        usage = {c.name: c.report() for c in self.children}
        if self.retired:
            usage["netem"]["restarts"] = [c.report() for c in self.retired]
        return usage
