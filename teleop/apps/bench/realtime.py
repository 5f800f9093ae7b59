"""The networked groups that launch the three processes: `networked` (real time 10 s and 100 s,
SCHED_FIFO where allowed, lockstep and its equality with the in-process run) and `impairments`
(the proxy's CPU with every impairment on); run_launch, which the other launching groups share."""

import tempfile
from pathlib import Path

from teleop.apps.bench.table import SCENARIOS, disk_mb, fmt, target
from teleop.config import scenario, system
from teleop.runners import inprocess as runner


def run_launch(clock: str, duration_s: float, tmp: Path, secure: Path | None = None, rt_priority: int | None = None,
            insecure: bool = False, overrides: tuple[str, ...] = (), tag: str = "", **kw) -> dict:
    from teleop.apps.launch import launch

    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path, list(overrides)), "s2", "B", None, duration_s)
    out = tmp / (f"{clock}-{duration_s:g}{'-tls' if secure else ''}{'-insecure' if insecure else ''}"
                 f"{f'-rt{rt_priority}' if rt_priority else ''}{'-' + kw['run_id'] if 'run_id' in kw else ''}{tag}")
    return launch(rs, path, list(overrides), clock, out, direct=False, force=False, progress=False, secure=secure,
                  rt_priority=rt_priority, insecure=insecure, **kw)


# Every impairment on, in both directions, at rates a real link shows (docs/link-emulation.md).
ALL_IMPAIRMENTS = ("jitter=normal:sigma=0.005,corr=0.25;reorder=true;duplicate=0.01;corrupt=0.005;"
                   "rate=2000,queue=200;slot=1,3;loss=ge:p=0.01,r=0.3")


def bench_impairments(duration_s: float = 20.0) -> None:
    """The proxy's real-time CPU without impairments and with every one of them on (target: +10 %)."""
    with tempfile.TemporaryDirectory() as tmp:
        base = run_launch("realtime", duration_s, Path(tmp))
        link = f"constant:0.3;{ALL_IMPAIRMENTS}"
        full = run_launch("realtime", duration_s, Path(tmp), overrides=(f"delay.d1={link}", f"delay.d2={link}"),
                       tag="-impaired")
    cpu0, cpu1 = base["processes"]["netem"]["cpu_s"], full["processes"]["netem"]["cpu_s"]
    print(f"netem real time {duration_s:g} s, proxy CPU: {cpu0:.2f} s plain, {cpu1:.2f} s with every impairment "
          f"({100 * (cpu1 / cpu0 - 1):+.1f} %, target <= +10 %)")
    for head, m in (("plain", base), ("impaired", full)):
        lt = {site: m["timing"][site]["tick_lateness_ms"]["p99"] for site in ("leader", "follower")}
        print(f"  {head}: delay error d1 {fmt(m['link']['d1']['delay_error_ms'])}, d2 "
              f"{fmt(m['link']['d2']['delay_error_ms'])}; tick lateness p99 {lt['leader']:.2f}/{lt['follower']:.2f} ms")
    for d in ("d1", "d2"):
        r = full["link"][d]["realised"]
        print(f"  {d} impaired: imposed p50 {r['imposed_delay_ms']['p50']:.2f} / achieved p50 "
              f"{r['achieved_delay_ms']['p50']:.2f} ms, KS {r['ks_distance']:.3f}; {r['counts']}")


RT_PRIORITY = 10   # the SCHED_FIFO priority of the second real-time run, where the system allows it


def _print_realtime(m: dict, head: str, targets: str | None = None) -> None:
    """The timing of a real-time run; targets: the name under which its p99s enter the table."""
    for site in ("leader", "follower"):
        t = m["timing"][site]
        print(f"{head}, {site}: tick lateness {fmt(t['tick_lateness_ms'])} (target p99 <= 1 ms), "
              f"overruns {t['overruns']}, drift {t['drift_ms']:.3f} ms (target <= 5 ms)")
    for d in ("d1", "d2"):
        link = m["link"][d]
        print(f"{head}, {d}: achieved - imposed delay {fmt(link['delay_error_ms'])} "
              f"(target p99 <= 2 ms); sent {link['sent']}, delivered {link['delivered']}")
    if targets:
        target(f"{targets}: delay error p99 (worst direction)",
                max(m["link"][d]["delay_error_ms"]["p99"] for d in ("d1", "d2")), 2.0, "ms")
        target(f"{targets}: tick lateness p99 (worst site)",
                max(m["timing"][s]["tick_lateness_ms"]["p99"] for s in ("leader", "follower")), 1.0, "ms")



def bench_networked() -> None:
    """Real time, 100 s, twice: under the normal scheduler (as `teleop launch` runs by default),
    then, where the system allows it, with every process under SCHED_FIFO (--rt-priority); then
    lockstep, 100 s, and its equality with the in-process run."""
    from teleop.net import pacing

    with tempfile.TemporaryDirectory() as tmp:
        short = run_launch("realtime", 10.0, Path(tmp))
        _print_realtime(short, "realtime 10 s, normal scheduler", targets="real time 10 s, normal scheduler")
        m = run_launch("realtime", 100.0, Path(tmp))
        _print_realtime(m, "realtime 100 s, normal scheduler (secured: the default)",
                        targets="real time 100 s, normal scheduler")
        disk = disk_mb(Path(tmp) / "realtime-100")
        cores = sum(p["cpu_s"] for p in m["processes"].values()) / 100.0
        print(f"realtime 100 s (what make demo runs): {disk:.0f} MB on disk (target <= 100 MB); the three processes "
              f"together {cores:.2f} core (target <= 0.6), "
              f"{1e6 * cores * 100.0 / m['link']['d1']['sent']:.0f} µs of CPU per tick")
        target("make demo (100 s real time): disk written", disk, 100.0, "MB", ".0f")
        target("real time: CPU of the three processes", cores, 0.6, "core")
        _print_realtime(run_launch("realtime", 100.0, Path(tmp), insecure=True), "realtime 100 s, --insecure")
        for name, p in m["processes"].items():
            print(f"realtime, {name}: CPU {p['cpu_s']:.1f} s over 100 s ({p['cpu_s']:.0f} %), peak RSS "
                  f"{p['max_rss_mb']:.0f} MB at 100 s vs {short['processes'][name]['max_rss_mb']:.0f} MB at 10 s")
        for site, sv in m["supervision"].items():
            print(f"realtime 100 s, {site} link: " + ", ".join(f"{k} {v:.3f} s" for k, v in sv["time_in_state_s"].items())
                  + f"; safe stops {sv['safe_stops']}, longest bridge {sv['longest_bridge_s'] * 1e3:.0f} ms")
        try:
            pacing.probe_priority(RT_PRIORITY)
        except pacing.PriorityError as exc:
            print(f"realtime 100 s, SCHED_FIFO: not run ({exc})")
        else:
            _print_realtime(run_launch("realtime", 100.0, Path(tmp), rt_priority=RT_PRIORITY),
                            f"realtime 100 s, SCHED_FIFO {RT_PRIORITY}")
        ls = run_launch("lockstep", 100.0, Path(tmp))
        print(f"lockstep 100 s Test B s2: {ls['wall_s']:.1f} s wall including start-up (target <= 10 s)")
        target("lockstep 100 s over Zenoh", ls["wall_s"], 10.0, "s", ".1f")
        import numpy as np

        rs = system.spec(scenario.load(SCENARIOS / "test_b.toml"), "s2", "B", None, 100.0)
        ref = runner.simulate(rs)
        got = np.load(Path(tmp) / "lockstep-100" / "trajectory.npz")
        differ = [k for k, v in ref.trajectory.items() if not np.array_equal(got[k], v, equal_nan=True)]
        same = not differ and ls["events"] == ref.metrics["events"]
        print(f"lockstep 100 s vs teleop simulate: {'bit-for-bit equal' if same else 'DIFFER in ' + ', '.join(differ or ['events'])}"
              f" ({len(ref.trajectory)} arrays, {rs.n_ticks} ticks)")
