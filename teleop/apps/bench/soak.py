"""The `soak` group: an hour's run, lockstep and real time, every process's memory sampled, the
disk per minute of each record level, the real-time tails against a run of 100 s."""

import tempfile
import time
from pathlib import Path

from teleop.apps.bench.realtime import run_launch
from teleop.apps.bench.table import RESULTS, disk_mb, target


SOAK_SAMPLE_S = 10.0     # every process's resident memory, sampled this often
SOAK_SETTLED_S = 60.0    # growth counts from the first sample at or after this (start-up and warm-up done)
SOAK_GROWTH_MB = 5.0     # target: growth per process after the first minute


def _soak_name(proc) -> str:
    """leader, follower or netem for a launched process (by the module it runs); "" for another
    or one that has exited."""
    import psutil

    try:
        cmd = proc.cmdline()
    except psutil.Error:
        return ""
    module = cmd[cmd.index("-m") + 1] if "-m" in cmd else ""
    return {"leader_site": "leader", "follower_site": "follower", "netem": "netem"}.get(module, "")


def _soak_run(clock: str, duration_s: float, tmp: Path, level: str) -> tuple[dict, dict[str, list], float]:
    """A launch in a thread, every process's RSS [MB] sampled every SOAK_SAMPLE_S s of wall time
    (name -> [(s since the start, MB)]; `launch`: this process, which assembles the run), and
    the launcher's peak RSS while it assembled (polled every 0.2 s once the sites had exited)."""
    import threading

    import psutil

    me = psutil.Process()
    samples: dict[str, list] = {"launch": []}
    got: dict = {}
    peak = [0.0]

    def run() -> None:
        try:
            got["m"] = run_launch(clock, duration_s, tmp, level=level, tag=f"-{level}")
        except BaseException as exc:
            got["error"] = exc

    t0 = time.monotonic()
    worker = threading.Thread(target=run)
    worker.start()
    next_sample = t0
    while worker.is_alive():
        now = time.monotonic()
        kids = {_soak_name(c): c for c in me.children(recursive=True) if _soak_name(c)}
        if not any(name in kids for name in ("leader", "follower")) and now - t0 > 5.0:
            peak[0] = max(peak[0], me.memory_info().rss / 1e6)   # the sites are done: assembling
        if now >= next_sample:
            for name, proc in [("launch", me), *kids.items()]:
                try:
                    samples.setdefault(name, []).append((now - t0, proc.memory_info().rss / 1e6))
                except psutil.NoSuchProcess:
                    pass
            next_sample += SOAK_SAMPLE_S
        worker.join(timeout=0.2)
    if "error" in got:
        raise got["error"]
    return got["m"], samples, peak[0]


def _growth_mb(series: list) -> float | None:
    """Largest RSS after the first minute minus the RSS at the first minute (None: too short)."""
    settled = [mb for t, mb in series if t >= SOAK_SETTLED_S]
    return max(settled) - settled[0] if len(settled) >= 2 else None


def _tails(m: dict) -> tuple[float, float]:
    """(worst direction's delay error p99, worst site's tick lateness p99) [ms]."""
    return (max(m["link"][d]["delay_error_ms"]["p99"] for d in ("d1", "d2")),
            max(m["timing"][s]["tick_lateness_ms"]["p99"] for s in ("leader", "follower")))


def bench_soak(lockstep_s: float = 3600.0, realtime_s: float = 600.0, reference_s: float = 100.0,
               level_s: float = 60.0) -> None:
    """An hour's run: lockstep for lockstep_s simulated seconds and real time for realtime_s, at
    the record level for long runs (control), each process's RSS sampled every SOAK_SAMPLE_S s
    (target: growth <= SOAK_GROWTH_MB after the first minute), the launcher's peak while it
    assembles, the disk per minute of each record level (a lockstep run of level_s per level),
    and the real-time tails against a run of reference_s (target: no worse)."""
    from teleop.results import record

    with tempfile.TemporaryDirectory() as tmp:
        for level in record.LEVELS:
            run_launch("lockstep", level_s, Path(tmp), level=level, tag=f"-{level}")
            per_min = disk_mb(Path(tmp) / f"lockstep-{level_s:g}-{level}") * 60.0 / level_s
            print(f"soak: record {level}, lockstep {level_s:g} s: {per_min:.2f} MB of disk per minute")
        for clock, duration_s in (("lockstep", lockstep_s), ("realtime", realtime_s)):
            m, samples, assembling = _soak_run(clock, duration_s, Path(tmp), "control")
            disk = disk_mb(Path(tmp) / f"{clock}-{duration_s:g}-control")
            print(f"soak: {clock} {duration_s:g} s (record control) in {m['wall_s']:.0f} s wall: "
                  f"{disk:.1f} MB on disk, {disk * 60.0 / duration_s:.2f} MB per minute")
            for name, series in samples.items():
                growth = _growth_mb(series)
                if name != "launch" and growth is not None:
                    target(f"soak {clock} {duration_s:g} s: {name} RSS growth after the first minute", growth,
                            SOAK_GROWTH_MB, "MB", ".1f")
                print(f"soak: {clock} {name} RSS [MB] every {SOAK_SAMPLE_S:g} s: "
                      + " ".join(f"{mb:.0f}" for _, mb in series))
            base = samples["launch"][0][1]
            print(f"soak: {clock} launcher: {base:.0f} MB at the start, {assembling:.0f} MB at most while it assembled")
            if clock == "realtime":
                ref = run_launch("realtime", reference_s, Path(tmp), level="control", tag="-control")
                (e_long, l_long), (e_ref, l_ref) = _tails(m), _tails(ref)
                print(f"soak: real time {duration_s:g} s against {reference_s:g} s: delay error p99 {e_long:.3f} against "
                      f"{e_ref:.3f} ms, tick lateness p99 {l_long:.3f} against {l_ref:.3f} ms")
                RESULTS.append((f"soak real time {duration_s:g} s: delay error p99 against {reference_s:g} s",
                                f"{e_long:.3f} ms", f"<= {e_ref:.3f} ms", e_long <= e_ref))
                RESULTS.append((f"soak real time {duration_s:g} s: tick lateness p99 against {reference_s:g} s",
                                f"{l_long:.3f} ms", f"<= {l_ref:.3f} ms", l_long <= l_ref))
