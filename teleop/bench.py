"""`make bench`: the speed figures, printed. Machines here are shared and noisy, so each figure is
the median of several repetitions, and comparisons are ratios measured in the same run.
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from teleop import runner, scenario, system
from teleop.sweep import run_sweep

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_inprocess(repeat: int) -> None:
    sc = scenario.load(SCENARIOS / "test_b.toml")
    rs = system.spec(sc, "s2", "B")
    runner.simulate(system.spec(sc, "s2", "B", duration_s=0.1))  # load the compiled kernels
    wall = _median_time(lambda: runner.simulate(rs), repeat)
    fine = scenario.load(SCENARIOS / "test_b.toml", [f"run.substeps={2 * sc.run.substeps}"])
    m1 = runner.simulate(rs).metrics
    m2 = runner.simulate(system.spec(fine, "s2", "B")).metrics
    worst = max(abs(m1[k] - m2[k]) / abs(m2[k]) for k in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"))
    print(f"in-process Test B s2, {rs.duration_s:g} s at h = {1e3 / sc.run.exchange_hz / sc.run.substeps:g} ms: "
          f"median {wall:.3f} s wall over {repeat} runs = {rs.duration_s / wall:.0f}x real time "
          f"(target <= 1 s); halving h moves the Figure 8 metrics by at most {100 * worst:.3f} % (target < 1 %)")


def bench_sweep(jobs: int) -> None:
    sc = scenario.load(SCENARIOS / "test_c.toml")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rows = run_sweep(sc, Path(tmp) / "c", seeds=5, jobs=jobs, duration_s=None, force=False)
        wall = time.perf_counter() - t0
    print(f"Test C sweep, {len(rows)} runs of {sc.run.duration_s:g} s on {jobs} workers: {wall:.1f} s wall "
          f"(target <= 30 s), {wall / len(rows) * jobs:.2f} s per run per worker")


def _launch(clock: str, duration_s: float, tmp: Path) -> dict:
    from teleop.launch import launch

    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s2", "B", None, duration_s)
    return launch(rs, path, [], clock, tmp / f"{clock}-{duration_s:g}", direct=False, force=False, progress=False)


def _fmt(p: dict) -> str:
    return f"p50 {p['p50']:.3f} / p99 {p['p99']:.3f} / max {p['max']:.3f} ms"


def bench_networked() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        short = _launch("realtime", 10.0, Path(tmp))
        m = _launch("realtime", 100.0, Path(tmp))
        for site in ("leader", "follower"):
            t = m["timing"][site]
            print(f"realtime 100 s, {site}: tick lateness {_fmt(t['tick_lateness_ms'])} (target p99 <= 2 ms), "
                  f"overruns {t['overruns']}, drift {t['drift_ms']:.3f} ms (target <= 5 ms)")
        for d in ("d1", "d2"):
            link = m["link"][d]
            print(f"realtime 100 s, {d}: achieved - imposed delay {_fmt(link['delay_error_ms'])} "
                  f"(target p50 <= 1, p99 <= 3 ms); sent {link['sent']}, delivered {link['delivered']}")
        for name, p in m["processes"].items():
            print(f"realtime, {name}: CPU {p['cpu_s']:.1f} s over 100 s ({p['cpu_s']:.0f} %), peak RSS "
                  f"{p['max_rss_mb']:.0f} MB at 100 s vs {short['processes'][name]['max_rss_mb']:.0f} MB at 10 s")
        ls = _launch("lockstep", 100.0, Path(tmp))
        print(f"lockstep 100 s Test B s2: {ls['wall_s']:.1f} s wall including start-up (target <= 30 s)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.bench", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", choices=["inprocess", "sweep", "networked"], action="append")
    args = p.parse_args(argv)
    only = set(args.only or ["inprocess", "sweep", "networked"])
    if "inprocess" in only:
        bench_inprocess(args.repeat)
    if "sweep" in only:
        bench_sweep(args.jobs)
    if "networked" in only:
        bench_networked()
    return 0


if __name__ == "__main__":
    sys.exit(main())
