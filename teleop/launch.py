"""`teleop launch`: start the proxy and both sites as processes, watch them, assemble the run.

The launcher starts every process the run needs (netem, which is also the Zenoh router, unless
--direct; then leader and follower), shows progress, stops them all on Ctrl-C or when any child
fails (naming it and its last words), and on success writes DIR/metrics.json (the simulation's
keys plus `link` and `timing`), DIR/trajectory.npz (both sites aligned on simulation time) and
each process's own outputs under DIR/leader, DIR/follower, DIR/netem. Like every run directory,
it is written whole or not at all.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from teleop import pacing, recording, system, trajectory
from teleop import supervision
from teleop.metrics import figure8, supervision_metrics
from teleop.outputs import check_target, write_json, write_npz
from teleop.report import run_metadata

STOP_GRACE_S = 5.0
NETEM_RESTARTS = 3       # real time: a proxy that dies is restarted this often (the sites stop safely meanwhile)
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
                if e["to"] == "bridging" or e["from"] == "bridging":
                    self.bridges[site] += e["to"] == "bridging"
                    continue  # brief and frequent: counted, not printed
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


class LaunchFailure(RuntimeError):
    pass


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
        Not wait4's ru_maxrss: Linux carries that across fork and exec, so every child reported
        the launcher's own size at the fork (333 MB for all three, whatever they did)."""
        try:
            for line in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    self.max_rss_mb = max(self.max_rss_mb, int(line.split()[1]) / 1024.0)
                    return
        except (OSError, ValueError):
            pass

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


def _percentiles(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}


def _load_rows(d: Path, width: int) -> np.ndarray:
    return np.fromfile(d / "rows.f64", dtype=np.float64).reshape(-1, width)


def link_metrics(stage: Path, direct: bool) -> dict:
    out = {}
    for direction, receiver, sender in (("d1", "leader", "follower"), ("d2", "follower", "leader")):
        rmeta = json.loads((stage / receiver / "meta.json").read_text())
        smeta = json.loads((stage / sender / "meta.json").read_text())
        arr = np.fromfile(stage / receiver / "arrivals.i64", dtype=np.int64).reshape(-1, 4)
        achieved_ms = (arr[:, 2] - arr[:, 1]) * 1e-6
        error_ms = achieved_ms - arr[:, 3] * 1e-6
        out[direction] = {"sent": smeta["sent"], "delivered": rmeta["delivered"],
                          "dropped": rmeta["drop_notices"] if not direct else 0,
                          "rejected": rmeta["rejected"] + rmeta["stale"],
                          "delay_error_ms": _percentiles(error_ms)}
    return out


def timing_metrics(stage: Path, period_s: float) -> dict:
    out = {}
    for site in ("leader", "follower"):
        meta = json.loads((stage / site / "meta.json").read_text())
        late_ms = np.fromfile(stage / site / "timing.f64", dtype=np.float64) * 1e-6
        out[site] = {"tick_lateness_ms": _percentiles(late_ms),
                     "overruns": int(np.sum(late_ms > period_s * 1e3)),
                     "drift_ms": None if meta["drift_ns"] is None else meta["drift_ns"] * 1e-6,
                     "scheduling": meta.get("scheduling", "normal")}
    return out


def assemble(stage: Path, rs: system.RunSpec, clock: str, direct: bool, processes: dict[str, dict],
             wall_s: float | None) -> dict:
    """metrics.json, trajectory.npz and the figures of the run whose processes wrote their outputs in
    stage/leader, stage/follower (and stage/netem). processes: name -> {exit, cpu_s, max_rss_mb} (None
    where unknown, as when the processes ran elsewhere: see assemble_dir)."""
    rows_m = _load_rows(stage / "leader", trajectory.LEADER_WIDTH)
    rows_f = _load_rows(stage / "follower", trajectory.FOLLOWER_WIDTH)
    n = min(len(rows_m), len(rows_f))
    t = np.arange(n) * (rs.period_ns * 1e-9)
    traj = trajectory.assemble(t, rows_m[:n], rows_f[:n])
    events = supervision.ordered([json.loads(line) for site in ("leader", "follower")
                                  for line in (stage / site / "events.jsonl").read_text().splitlines()])
    metrics = {**run_metadata(rs), **figure8(traj, rs.scenario.coupling.k_g),
               "events": [{k: e[k] for k in ("t", "site", "from", "to", "reason")} for e in events],
               "supervision": supervision_metrics(traj, rs.period_ns * 1e-9, truth_known=clock == "lockstep"),
               "clock": clock,
               "direct": direct, "wall_s": wall_s,
               "link": link_metrics(stage, direct),
               "timing": timing_metrics(stage, rs.period_ns * 1e-9) if clock == "realtime" else None,
               "processes": processes}
    write_json(stage / "metrics.json", metrics)
    write_npz(stage / "trajectory.npz", traj)
    from teleop import figures

    figures.run_figures(traj, stage, f"{rs.scenario.name} {rs.case} setting {rs.setting} ({clock})", rs.scenario.coupling.k_g)
    return metrics


class AssembleError(ValueError):
    """A run directory that cannot be assembled (a site's meta.json missing, or the sites disagree)."""


def assemble_dir(run_dir: Path, scenario_path: Path | None = None) -> tuple[dict, list[str]]:
    """Assemble, in place, a run whose processes ran elsewhere (Docker Compose, two hosts) and left
    their outputs in run_dir/leader, run_dir/follower (and run_dir/netem).

    The run is rebuilt from the sites' meta.json ("spec"), which must agree; `scenario_path`
    overrides the scenario file they name (relative to their working directory). CPU and memory
    figures are null: nobody measured them here. Returns the metrics and what makes the run
    incomplete (a site that did not complete, or fewer rows than ticks); empty when it is whole.
    """
    from teleop import scenario

    metas = {}
    for site in ("leader", "follower"):
        path = run_dir / site / "meta.json"
        try:
            metas[site] = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise AssembleError(f"{path}: {exc}") from None
        if "spec" not in metas[site]:
            raise AssembleError(f"{path}: no 'spec' (written by an older site)")
    for key in ("spec", "run_id", "clock"):
        if metas["leader"][key] != metas["follower"][key]:
            raise AssembleError(f"the sites ran different runs: {key} {metas['leader'][key]!r} (leader) "
                                f"vs {metas['follower'][key]!r} (follower)")
    spec, clock = metas["leader"]["spec"], metas["leader"]["clock"]
    sc = scenario.load(scenario_path or Path(spec["scenario"]), spec["overrides"])
    rs = system.spec(sc, spec["case"], spec["setting"], spec["seed"], spec["duration_s"])
    names = ("leader", "follower") if spec["direct"] else ("netem", "leader", "follower")
    processes = {name: {"exit": None, "cpu_s": None, "max_rss_mb": None,
                        "outcome": metas[name]["outcome"] if name in metas else None} for name in names}
    metrics = assemble(run_dir, rs, clock, spec["direct"], processes, None)
    problems = [f"{site}: {m['outcome']}, {m['rows']} of {rs.n_ticks} ticks" for site, m in metas.items()
                if m["outcome"] != "completed" or m["rows"] != rs.n_ticks]
    return metrics, problems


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


def launch(rs: system.RunSpec, scenario_path: Path, overrides: list[str], clock: str, out: Path, direct: bool,
           force: bool, run_id: str | None = None, progress: bool = True, secure: Path | None = None,
           port: int | None = None, rerun: recording.RerunSink = recording.RerunSink("save"),
           rt_priority: int | None = None) -> dict:
    """secure: certificate directory (teleop certs): every link TLS, each process its own identity,
    the router's access rules. port: the router's loopback port (default: a free one). rerun: the
    processes' Rerun sink; with save (the default) each writes DIR/<name>/recording.rrd and they
    are merged into DIR/recording.rrd. rt_priority: every process under SCHED_FIFO at this
    priority (teleop/pacing.py), refused before anything starts if the system would refuse it."""
    check_target(out, force)
    pacing.probe_priority(rt_priority)
    system.link(rs)
    run_id = run_id or f"run-{os.getpid()}-{time.time_ns() % 10**9}"
    if secure is not None:
        from teleop import transport

        secure = Path(secure).resolve()
        for name in ("leader", "follower") if direct else ("netem", "leader", "follower"):
            transport.secured(secure, name)  # a missing file is a user error, before anything starts
    endpoint = f"{'tcp' if secure is None else 'tls'}/127.0.0.1:{port or free_port()}"
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    common = ["--scenario", str(scenario_path), "--case", rs.case, "--setting", rs.setting, "--seed", str(rs.seed),
              "--duration", repr(rs.duration_s), "--run-id", run_id, "--clock", clock]
    for item in overrides:
        common += ["--set", item]
    if secure is not None:
        common += ["--secure", str(secure)]
    common += recording.for_children(rerun).argv()
    if rt_priority is not None:
        common += ["--rt-priority", str(rt_priority)]
    plan = [] if direct else [("netem", ["-m", "netem", "--listen", endpoint])]
    site_net = ["--direct", "--listen", endpoint, "--connect", endpoint] if direct else ["--connect", endpoint]
    plan += [("leader", ["-m", "leader_site"] + site_net), ("follower", ["-m", "follower_site"] + site_net)]
    children: list[Child] = []
    retired: list[Child] = []
    t0 = time.perf_counter()

    def spawn(name: str, args: list[str], out_dir: Path) -> Child:
        out_dir.mkdir()
        err = out_dir / "stderr.log"
        with open(err, "wb") as fh:
            proc = subprocess.Popen([sys.executable, *args, *common, "--out", str(out_dir)],
                                    stdout=subprocess.DEVNULL, stderr=fh, start_new_session=True)
        return Child(name, proc, err)

    try:
        for name, args in plan:
            children.append(spawn(name, args, stage / name))
        rows_path = stage / "follower" / "rows.f64"
        row_bytes = trajectory.FOLLOWER_WIDTH * 8
        events = EventTail(stage, echo=progress)
        while True:
            for c in children:
                c.poll()
            events.poll()
            sites = [c for c in children if c.name != "netem"]
            proxy = next((c for c in children if c.name == "netem"), None)
            if (proxy is not None and proxy.status not in (None, 0) and clock == "realtime"
                    and len(retired) < NETEM_RESTARTS and all(c.status is None for c in sites)):
                # The sites stop safely on their own while it is gone; a new proxy lets them recover.
                _say(progress, f"netem exited with status {proxy.status}"
                     + (f" ({proxy.last_words()})" if proxy.last_words() else "")
                     + f"; the sites stop safely; restarting it ({len(retired) + 1} of {NETEM_RESTARTS})")
                retired.append(proxy)
                children[children.index(proxy)] = spawn("netem", plan[0][1], stage / f"netem-{len(retired)}")
                continue
            failed = [c for c in children if c.status not in (None, 0)]
            if failed:
                c = failed[0]
                words = c.last_words()
                survivors = [s for s in sites if s.status is None]
                _await_safe_stop(children, survivors, events, rs)
                _stop(children)
                states = "; ".join(events.describe(s.name) for s in survivors)
                raise LaunchFailure(f"{c.name} exited with status {c.status}" + (f": {words}" if words else "")
                                    + (f"; {states}" if states else "") + "; stopped the others")
            if all(c.status == 0 for c in sites):
                # The proxy exits by itself once both sites are gone; give it a moment, then stop it.
                deadline = time.monotonic() + STOP_GRACE_S
                while time.monotonic() < deadline and any(c.poll() is None for c in children):
                    time.sleep(0.02)
                _stop(children)
                events.poll()
                break
            if progress and sys.stderr.isatty() and rows_path.exists():
                t_sim = rows_path.stat().st_size / row_bytes * rs.period_ns * 1e-9
                sys.stderr.write(f"\r  {clock}: t = {t_sim:6.1f} / {rs.duration_s:g} s")
                sys.stderr.flush()
            time.sleep(0.1)
        if progress and sys.stderr.isatty():
            sys.stderr.write("\n")
        usage = {c.name: {"exit": c.status, "cpu_s": c.cpu_s, "max_rss_mb": c.max_rss_mb} for c in children}
        if retired:
            usage["netem"]["restarts"] = [{"exit": c.status, "cpu_s": c.cpu_s, "max_rss_mb": c.max_rss_mb} for c in retired]
        metrics = assemble(stage, rs, clock, direct, usage, time.perf_counter() - t0)
        recording.merge(sorted(stage.glob(f"*/{recording.FILE_NAME}")), stage / recording.FILE_NAME)
    except LaunchFailure as exc:
        _stop(children)
        recording.merge(sorted(stage.glob(f"*/{recording.FILE_NAME}")), stage / recording.FILE_NAME)  # to see why
        kept = out.with_name(out.name + ".failed")
        shutil.rmtree(kept, ignore_errors=True)
        os.replace(stage, kept)
        raise LaunchFailure(f"{exc}; the processes' outputs are in {kept}") from None
    except BaseException:
        _stop(children)
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    os.replace(stage, out)
    return metrics
