"""`make bench`: the speed figures, printed. Machines here are shared and noisy, so each figure is
the median of several repetitions, and comparisons are ratios measured in the same run.
"""

import argparse
import sys
from functools import partial
from pathlib import Path

from teleop.apps.bench import docs
from teleop.apps.bench.flood import bench_flood
from teleop.apps.bench.floor import bench_floor
from teleop.apps.bench.host import bench_host, print_steal
from teleop.apps.bench.inprocess import bench_inprocess, bench_schemes, bench_startup
from teleop.apps.bench.operator import bench_operator
from teleop.apps.bench.realtime import bench_impairments, bench_networked
from teleop.apps.bench.recording import bench_recording
from teleop.apps.bench.soak import bench_soak
from teleop.apps.bench.studies import bench_short_runs, bench_study, bench_sweep
from teleop.apps.bench.table import print_targets
from teleop.apps.bench.tick import bench_tick
from teleop.apps.bench.tls import bench_tls
from teleop.host import cpu_ticks

GROUPS = ("inprocess", "startup", "tick", "floor", "schemes", "sweep", "study", "networked", "recording", "tls", "flood",
          "impairments", "operator", "soak")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.apps.bench", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", choices=GROUPS, action="append")
    p.add_argument("--soak-lockstep", type=float, default=3600.0, metavar="S",
                   help="simulated seconds of the soak group's lockstep run (default 3600)")
    p.add_argument("--soak-realtime", type=float, default=600.0, metavar="S",
                   help="seconds of the soak group's real-time run (default 600)")
    p.add_argument("--study-duration", type=float, help="simulated seconds per run of the study bench (default: Test C's)")
    p.add_argument("--tick-duration", type=float, default=30.0, metavar="S",
                   help="seconds of the tick group's real-time run (default 30)")
    p.add_argument("--tick-window", type=float, default=15.0, metavar="S",
                   help="seconds in the middle of that run over which each thread's CPU is read (default 15)")
    p.add_argument("--floor-duration", type=float, default=5.0, metavar="S",
                   help="seconds of each of the floor group's arrangements (default 5)")
    p.add_argument("--sweep-seeds", type=int, default=5, metavar="N",
                   help="seeds of the sweep group's Test C (default 5)")
    p.add_argument("--sweep-duration", type=float, metavar="S",
                   help="simulated seconds per run of the sweep group (default: Test C's)")
    p.add_argument("--tls-duration", type=float, default=10.0, metavar="S",
                   help="seconds of each of the tls group's real-time runs (default 10)")
    p.add_argument("--tls-pairs", type=int, default=2, metavar="N",
                   help="pairs of plain and TLS runs the tls group alternates (default 2)")
    p.add_argument("--flood-duration", type=float, default=20.0, metavar="S",
                   help="seconds of each of the flood group's real-time runs (default 20)")
    p.add_argument("--operator-duration", type=float, default=20.0, metavar="S",
                   help="seconds of each of the operator group's real-time runs (default 20)")
    p.add_argument("--operator-pairs", type=int, default=2, metavar="N",
                   help="pairs of runs without and with the console the operator group alternates (default 2)")
    p.add_argument("--docs", type=Path, metavar="PAGE",
                   help=f"also write the figures into PAGE between the lines {docs.DOCS_BEGIN!r} and {docs.DOCS_END!r}")
    args = p.parse_args(argv)
    if args.docs is not None:
        alone = tuple(args.only) if args.only and set(args.only) != set(GROUPS) else ()
        return docs.fill(args.docs, partial(_run, args), alone)
    return _run(args)


def _run(args) -> int:
    only = set(args.only or GROUPS)
    steal0 = cpu_ticks()
    bench_host()
    if "inprocess" in only:
        bench_inprocess(args.repeat)
    if "startup" in only:
        bench_startup(args.repeat)
    if "tick" in only:
        bench_tick(args.repeat, args.tick_duration, args.tick_window)
    if "floor" in only:
        bench_floor(args.floor_duration)
    if "schemes" in only:
        bench_schemes(args.repeat)
    if "sweep" in only:
        bench_sweep(args.jobs, args.sweep_seeds, args.sweep_duration)
    if "study" in only:
        bench_study(args.jobs, args.study_duration)
        bench_short_runs(args.jobs)
    if "networked" in only:
        bench_networked()
    if "recording" in only:
        bench_recording(args.repeat)
    if "tls" in only:
        bench_tls(args.tls_duration, args.tls_pairs)
    if "flood" in only:
        bench_flood(args.flood_duration)
    if "impairments" in only:
        bench_impairments()
    if "operator" in only:
        bench_operator(args.operator_duration, args.operator_pairs)
    if "soak" in only:
        bench_soak(args.soak_lockstep, args.soak_realtime)
    print_steal(steal0)
    print_targets()
    return 0


if __name__ == "__main__":
    sys.exit(main())
