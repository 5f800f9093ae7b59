"""`teleop launch`: start the proxy and both sites as processes, watch them, assemble the run.

The launcher starts every process the run needs (netem, which is also the Zenoh router, unless
--direct; then leader and follower), shows progress, stops them all on Ctrl-C or when any child
fails (naming it and its last words), and on success writes DIR/metrics.json (the simulation's
keys plus `link` and `timing`), DIR/trajectory.npz (both sites aligned on simulation time) and
each process's own outputs under DIR/leader, DIR/follower, DIR/netem. Like every run directory,
it is written whole or not at all.
"""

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

from teleop import system, trajectory
from teleop.metrics import figure8
from teleop.outputs import check_target, write_json, write_npz
from teleop.report import run_metadata

STOP_GRACE_S = 5.0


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
            pid, status, usage = os.wait4(self.proc.pid, os.WNOHANG)
            if pid:
                self.status = os.waitstatus_to_exitcode(status)
                self.proc.returncode = self.status
                self.cpu_s = usage.ru_utime + usage.ru_stime
                self.max_rss_mb = usage.ru_maxrss / 1024.0
        return self.status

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
                     "drift_ms": None if meta["drift_ns"] is None else meta["drift_ns"] * 1e-6}
    return out


def assemble(stage: Path, rs: system.RunSpec, clock: str, direct: bool, children: list[Child], wall_s: float) -> dict:
    rows_m = _load_rows(stage / "leader", trajectory.LEADER_WIDTH)
    rows_f = _load_rows(stage / "follower", trajectory.FOLLOWER_WIDTH)
    n = min(len(rows_m), len(rows_f))
    t = np.arange(n) * (rs.period_ns * 1e-9)
    traj = trajectory.assemble(t, rows_m[:n], rows_f[:n])
    metrics = {**run_metadata(rs), **figure8(traj, rs.scenario.coupling.k_g), "clock": clock,
               "direct": direct, "wall_s": wall_s,
               "link": link_metrics(stage, direct),
               "timing": timing_metrics(stage, rs.period_ns * 1e-9) if clock == "realtime" else None,
               "processes": {c.name: {"exit": c.status, "cpu_s": c.cpu_s, "max_rss_mb": c.max_rss_mb} for c in children}}
    write_json(stage / "metrics.json", metrics)
    write_npz(stage / "trajectory.npz", traj)
    from teleop import figures

    figures.run_figures(traj, stage, f"{rs.scenario.name} {rs.case} setting {rs.setting} ({clock})", rs.scenario.coupling.k_g)
    return metrics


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
           force: bool, run_id: str | None = None, progress: bool = True) -> dict:
    check_target(out, force)
    system.link(rs)
    run_id = run_id or f"run-{os.getpid()}-{time.time_ns() % 10**9}"
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    common = ["--scenario", str(scenario_path), "--case", rs.case, "--setting", rs.setting, "--seed", str(rs.seed),
              "--duration", repr(rs.duration_s), "--run-id", run_id, "--clock", clock]
    for item in overrides:
        common += ["--set", item]
    plan = [] if direct else [("netem", ["-m", "netem", "--listen", endpoint])]
    site_net = ["--direct", "--listen", endpoint, "--connect", endpoint] if direct else ["--connect", endpoint]
    plan += [("leader", ["-m", "leader_site"] + site_net), ("follower", ["-m", "follower_site"] + site_net)]
    children: list[Child] = []
    t0 = time.perf_counter()
    try:
        for name, args in plan:
            (stage / name).mkdir()
            err = stage / name / "stderr.log"
            with open(err, "wb") as fh:
                proc = subprocess.Popen([sys.executable, *args, *common, "--out", str(stage / name)],
                                        stdout=subprocess.DEVNULL, stderr=fh, start_new_session=True)
            children.append(Child(name, proc, err))
        rows_path = stage / "follower" / "rows.f64"
        row_bytes = trajectory.FOLLOWER_WIDTH * 8
        while True:
            for c in children:
                c.poll()
            failed = [c for c in children if c.status not in (None, 0)]
            if failed:
                c = failed[0]
                words = c.last_words()
                _stop(children)
                raise LaunchFailure(f"{c.name} exited with status {c.status}" + (f": {words}" if words else "")
                                    + "; stopped the others")
            if all(c.status == 0 for c in children if c.name != "netem"):
                # The proxy exits by itself once both sites are gone; give it a moment, then stop it.
                deadline = time.monotonic() + STOP_GRACE_S
                while time.monotonic() < deadline and any(c.poll() is None for c in children):
                    time.sleep(0.02)
                _stop(children)
                break
            if progress and sys.stderr.isatty() and rows_path.exists():
                t_sim = rows_path.stat().st_size / row_bytes * rs.period_ns * 1e-9
                sys.stderr.write(f"\r  {clock}: t = {t_sim:6.1f} / {rs.duration_s:g} s")
                sys.stderr.flush()
            time.sleep(0.1)
        if progress and sys.stderr.isatty():
            sys.stderr.write("\n")
        metrics = assemble(stage, rs, clock, direct, children, time.perf_counter() - t0)
    except BaseException:
        _stop(children)
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        shutil.rmtree(out)
    os.replace(stage, out)
    return metrics
