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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.bench", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", choices=["inprocess", "sweep"], action="append")
    args = p.parse_args(argv)
    only = set(args.only or ["inprocess", "sweep"])
    if "inprocess" in only:
        bench_inprocess(args.repeat)
    if "sweep" in only:
        bench_sweep(args.jobs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
