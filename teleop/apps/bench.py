"""`make bench`: the speed figures, printed. Machines here are shared and noisy, so each figure is
the median of several repetitions, and comparisons are ratios measured in the same run.
"""

import argparse
import contextlib
import io
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from teleop.apps.tickprofile import median_s
from teleop.config import scenario, system
from teleop.host import cpu_ticks
from teleop.runners import inprocess as runner
from teleop.results.outputs import write_text_atomic

SCENARIOS = Path(__file__).resolve().parents[2] / "scenarios"
TEST_B = SCENARIOS / "test_b.toml"

# The speed targets (issue 15), each with the figure this run measured: printed as a table at the end.
RESULTS: list[tuple[str, str, str, bool]] = []


def _target(figure: str, value: float, target: float, unit: str, fmt: str = ".2f") -> None:
    RESULTS.append((figure, f"{value:{fmt}} {unit}", f"<= {target:{fmt}} {unit}", value <= target))


def print_targets() -> None:
    """The table of targets, one row each: the figure, what this run measured, the target, met."""
    if not RESULTS:
        return
    width = max(len(r[0]) for r in RESULTS)
    print("\ntargets:")
    for figure, got, target, met in RESULTS:
        verdict = "" if target == "-" else "met" if met else "MISSED"
        print(f"  {figure:<{width}}  {got:>12}  {target:>14}  {verdict}")


def _lone_run(rs, threads: int = 1) -> float:
    """simulate(rs) as a lone command meets it: nothing a run before it decided is kept (its
    network, its sine profiles' samplings). Returns its wall time [s]."""
    runner.forget_networks()
    t0 = time.perf_counter()
    runner.simulate(rs, threads=threads)
    return time.perf_counter() - t0


def bench_inprocess(repeat: int) -> None:
    sc = scenario.load(SCENARIOS / "test_b.toml")
    rs = system.spec(sc, "s2", "B")
    for threads in (1, 2):   # load the compiled kernels
        runner.simulate(system.spec(sc, "s2", "B", duration_s=0.1), threads=threads)
    # One thread (a study's workers) and two (`teleop simulate` where it may use two CPUs), alternated:
    # the host's swings fall on both alike.
    walls = {1: [], 2: []}
    for _ in range(repeat):
        for threads in walls:
            walls[threads].append(_lone_run(rs, threads))
    wall, one = statistics.median(walls[2]), statistics.median(walls[1])
    fine = scenario.load(SCENARIOS / "test_b.toml", [f"run.substeps={2 * sc.run.substeps}"])
    m1 = runner.simulate(rs).metrics
    m2 = runner.simulate(system.spec(fine, "s2", "B")).metrics
    worst = max(abs(m1[k] - m2[k]) / abs(m2[k]) for k in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"))
    print(f"in-process Test B s2, {rs.duration_s:g} s at h = {1e3 / sc.run.exchange_hz / sc.run.substeps:g} ms: "
          f"simulate(threads=2), each site in a thread of its own, median {wall:.3f} s wall over {repeat} runs = "
          f"{rs.duration_s / wall:.0f}x real time (target <= 0.20 s); in one thread {one:.3f} s (ratio "
          f"{one / wall:.2f}, alternated); halving h moves the Figure 8 metrics by at most {100 * worst:.3f} % "
          f"(target < 1 %)")
    _target("in-process 100 s Test B s2 (simulate(threads=2))", wall, 0.20, "s", ".3f")
    RESULTS.append(("in-process 100 s Test B s2 in one thread (reference)", f"{one:.3f} s", "-", True))


def _command_s(args: list[str], env: dict | None = None, cwd: Path | None = None) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "teleop.apps.cli", *args], check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, env=env, cwd=cwd)
    return time.perf_counter() - t0


def bench_startup(repeat: int) -> None:
    """`teleop simulate` of the 100 s run as a user types it, whole command, warm cache (median of
    repeat); a new checkout: a fresh copy of these sources with an empty cache, its set-up's
    `teleop compile` (what make runs once per version of the sources; one run: it is a
    compilation) and then its first command; and the first command of a version nothing compiled
    ahead (no set-up: the command compiles, with its progress line), 0.1 s simulated."""
    import shutil

    from teleop.kernels.jit import PACKAGES, ROOT

    with tempfile.TemporaryDirectory() as tmp:
        args = ["simulate", str(TEST_B), "--case", "s2", "--setting", "B", "--out", f"{tmp}/s", "--force"]
        _command_s(args)   # the cache of this version of the sources
        wall = statistics.median(_command_s(args) for _ in range(repeat))
        clone = Path(tmp) / "clone"
        for pkg in PACKAGES:   # run from there, python -m imports the copy (the current directory first)
            shutil.copytree(ROOT / pkg, clone / pkg, ignore=shutil.ignore_patterns("__pycache__"))
        env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}   # the caches below, empty
        new = {**env, "XDG_CACHE_HOME": f"{tmp}/new-cache"}
        setup = _command_s(["compile", str(TEST_B)], new, cwd=clone)
        first = _command_s(["simulate", str(TEST_B), "--duration", "0.1", "--out", f"{tmp}/f"], new, cwd=clone)
        cold = _command_s(["simulate", str(TEST_B), "--duration", "0.1", "--out", f"{tmp}/c"],
                          {**env, "XDG_CACHE_HOME": f"{tmp}/cold-cache"})
    ahead = subprocess.run([sys.executable, "-c", "from teleop.kernels import aot; aot.exports(''); print(aot.status)"],
                           capture_output=True, text=True, check=True).stdout.strip()
    print(f"teleop simulate, Test B s2 100 s, whole command, warm cache: median {wall:.2f} s over {repeat} "
          f"(target <= 1.0 s; the kernels compiled ahead of time: {ahead}); a new checkout: its set-up's teleop compile {setup:.1f} s, then its first command "
          f"(0.1 s simulated) {first:.1f} s (target <= 8 s); the first command of a version not compiled ahead "
          f"(it compiles, 0.1 s simulated): {cold:.1f} s")
    _target("teleop simulate 100 s, whole command, warm", wall, 1.0, "s")
    RESULTS.append(("a new checkout's set-up: teleop compile, once per version (reference)", f"{setup:.1f} s", "-",
                    True))
    _target("first command in a new checkout, after its set-up", first, 8.0, "s", ".1f")
    RESULTS.append(("first command, nothing compiled ahead (it compiles; reference)", f"{cold:.1f} s", "-", True))


def bench_schemes(repeat: int) -> None:
    """The in-process 100 s run of Test B s2 under every built-in scheme: a scheme's laws are
    compiled into the run (teleop/schemes), so the paper's scheme (B) runs at the speed of the
    inprocess row's one thread, and the others at theirs (in one thread)."""
    from teleop import schemes

    sc = scenario.load(SCENARIOS / "test_b.toml")
    cells = []
    for name in schemes.builtin():
        runner.simulate(system.spec(sc, "s2", name, duration_s=0.1))  # load the compiled kernels
        rs = system.spec(sc, "s2", name)
        cells.append(f"{name} {median_s(lambda: _lone_run(rs), repeat):.3f} s")
    print(f"in-process Test B s2, 100 s, by scheme (median of {repeat}): " + ", ".join(cells))


# Test C in a process of its own, timed from the call of run_sweep (what `teleop sweep` does after
# its imports) to its outputs written: nothing this process imported or started before (a cluster,
# matplotlib) helps or hinders it, and its main module is not this one: started as `python -m`, a
# main module is imported again in every process the cluster's forkserver forks.
_SWEEP = """
import json, sys, tempfile, time
from pathlib import Path
from teleop.studies.sweep import run_sweep
with tempfile.TemporaryDirectory() as tmp:
    t0 = time.perf_counter()
    rows = run_sweep(Path(sys.argv[1]), [], Path(tmp) / "c", seeds=int(sys.argv[3]), jobs=int(sys.argv[2]),
                     duration_s=json.loads(sys.argv[4]), force=False)
    print(json.dumps({"wall": time.perf_counter() - t0, "runs": len(rows)}))
"""


def bench_sweep(jobs: int, seeds: int = 5, duration_s: float | None = None) -> None:
    path = SCENARIOS / "test_c.toml"
    sc = scenario.load(path)
    done = subprocess.run([sys.executable, "-c", _SWEEP, str(path), str(jobs), str(seeds), json.dumps(duration_s)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        raise RuntimeError(f"the Test C sweep failed:\n{done.stderr}")
    found = json.loads(done.stdout.splitlines()[-1])
    wall, n_runs, length = found["wall"], found["runs"], duration_s or sc.run.duration_s
    print(f"Test C sweep, {n_runs} runs of {length:g} s on {jobs} workers: {wall:.1f} s wall "
          f"(target <= 12 s; from the call of run_sweep in a new process to its outputs), "
          f"{wall / n_runs * jobs:.2f} s per run per worker")
    _target(f"Test C, {n_runs} runs of {length:g} s on {jobs} workers", wall, 12.0, "s", ".1f")


def _pool(runs, metrics, jobs: int) -> list[dict]:
    """The sweep's path before the studies: a spawn ProcessPoolExecutor, one future per run."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    from teleop.studies.tasks import run_task

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
        futures = [pool.submit(run_task, r.index, r.run_id, dict(r.point), r.spec, metrics) for r in runs]
        return [f.result() for f in as_completed(futures)]


def _dask_once(jobs: int, duration_s: float | None, seeds: int = 5, one_per_task: bool = False) -> None:
    """One Dask pass over Test C from nothing, in a process of its own (bench_study runs it so that
    no forkserver or warm worker of an earlier pass is reused); prints its figures as JSON.
    one_per_task: every run its own task, short or not (tasks.batches otherwise)."""
    from teleop.studies import engine, spec, tasks
    from teleop.studies.sweep import study

    st = study(SCENARIOS / "test_c.toml", [], seeds, duration_s)
    runs = spec.resolve(st)
    if one_per_task:   # at most one run per task (tasks.batches), whatever their length or network
        tasks.TASKS_PER_WORKER = len(runs)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rows = engine.run_study(st, Path(tmp) / "s", workers=jobs, figures=False, runs=runs).rows
        wall = time.perf_counter() - t0
    print(json.dumps({"wall": wall, "busy": sum(r["wall_s"] for r in rows),
                      "metrics": sorted((r["run_id"], r["rms_e_w"]) for r in rows)}))


def bench_study(jobs: int, duration_s: float | None = None, n_noop: int = 500) -> None:
    """Test C (105 runs) through the pool the sweep used before and through the study engine on a
    LocalCluster of as many workers, each timed from nothing (pool or cluster start, kernel loads)
    to the last row, in the order pool, Dask, Dask, pool so that a drift of the host's load falls
    on both alike; then the Dask task overhead per run."""
    from teleop.studies import spec, tasks
    from teleop.studies.sweep import study

    st = study(SCENARIOS / "test_c.toml", [], 5, duration_s)
    runs = spec.resolve(st)
    walls: dict[str, list[float]] = {"pool": [], "dask": []}
    busy: dict[str, list[float]] = {"pool": [], "dask": []}
    metrics: dict[str, list] = {}
    for path in ("pool", "dask", "dask", "pool"):
        if path == "pool":
            t0 = time.perf_counter()
            rows = _pool(runs, st.metrics, jobs)
            walls[path].append(time.perf_counter() - t0)
            busy[path].append(sum(r["wall_s"] for r in rows))
            metrics.setdefault(path, sorted((r["run_id"], r["rms_e_w"]) for r in rows))
        else:
            got = _dask_pass(jobs, duration_s)
            walls[path].append(got["wall"])
            busy[path].append(got["busy"])
            metrics.setdefault(path, [tuple(m) for m in got["metrics"]])
    with tasks.connect(None, jobs) as client:
        noop = tasks.empty_task_wall(client, n_noop)
    pool, dask = sum(walls["pool"]), sum(walls["dask"])
    n = len(runs)
    print(f"Test C as a study, {n} runs of {runs[0].spec.duration_s:g} s on {jobs} workers, twice each: sweep's pool "
          f"{' + '.join(f'{w:.1f}' for w in walls['pool'])} s, Dask {' + '.join(f'{w:.1f}' for w in walls['dask'])} s "
          f"wall = {100 * (dask / pool - 1):+.1f} % (target <= +10 %); one run in a worker {sum(busy['pool']) / (2 * n):.3f} "
          f"s (pool) and {sum(busy['dask']) / (2 * n):.3f} s (Dask); same metrics: "
          f"{'yes' if metrics['pool'] == metrics['dask'] else 'NO'}; Dask overhead per run "
          f"{1e3 * (dask * jobs - sum(busy['dask'])) / (2 * n):.0f} ms of worker time (cluster start, warm-up, "
          f"scheduling, table) against the pool's {1e3 * (pool * jobs - sum(busy['pool'])) / (2 * n):.0f} ms, "
          f"{1e3 * noop * jobs:.2f} ms per empty task")


def _dask_pass(jobs: int, duration_s: float | None, seeds: int = 5, one_per_task: bool = False) -> dict:
    proc = subprocess.run([sys.executable, "-c", f"from teleop.apps.bench import _dask_once; "
                           f"_dask_once({jobs}, {duration_s!r}, {seeds}, {one_per_task})"],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.splitlines()[-1])


def bench_short_runs(jobs: int, duration_s: float = 0.5, seeds: int = 10) -> None:
    """A study of many short runs (Test C's cases and settings, `seeds` seeds, duration_s each):
    every run its own Dask task against runs sharing tasks (teleop.studies.tasks.batches), each
    pass from nothing (the kernels loaded: an untimed pass first), in the order batched, one per
    task, one per task, batched."""
    walls: dict[bool, list[float]] = {False: [], True: []}
    metrics: dict[bool, list] = {}
    _dask_pass(jobs, duration_s, 1)   # every scheme's kernels in the cache first (not timed)
    for one in (False, True, True, False):
        got = _dask_pass(jobs, duration_s, seeds, one)
        walls[one].append(got["wall"])
        metrics.setdefault(one, [tuple(m) for m in got["metrics"]])
    n = len(metrics[False])
    print(f"a study of {n} runs of {duration_s:g} s on {jobs} workers: one task per run "
          f"{' + '.join(f'{w:.1f}' for w in walls[True])} s, short runs sharing tasks "
          f"{' + '.join(f'{w:.1f}' for w in walls[False])} s wall (ratio {sum(walls[False]) / sum(walls[True]):.2f}); "
          f"same metrics: {'yes' if metrics[True] == metrics[False] else 'NO'}")


def _launch(clock: str, duration_s: float, tmp: Path, secure: Path | None = None, rt_priority: int | None = None,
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
        base = _launch("realtime", duration_s, Path(tmp))
        link = f"constant:0.3;{ALL_IMPAIRMENTS}"
        full = _launch("realtime", duration_s, Path(tmp), overrides=(f"delay.d1={link}", f"delay.d2={link}"),
                       tag="-impaired")
    cpu0, cpu1 = base["processes"]["netem"]["cpu_s"], full["processes"]["netem"]["cpu_s"]
    print(f"netem real time {duration_s:g} s, proxy CPU: {cpu0:.2f} s plain, {cpu1:.2f} s with every impairment "
          f"({100 * (cpu1 / cpu0 - 1):+.1f} %, target <= +10 %)")
    for head, m in (("plain", base), ("impaired", full)):
        lt = {site: m["timing"][site]["tick_lateness_ms"]["p99"] for site in ("leader", "follower")}
        print(f"  {head}: delay error d1 {_fmt(m['link']['d1']['delay_error_ms'])}, d2 "
              f"{_fmt(m['link']['d2']['delay_error_ms'])}; tick lateness p99 {lt['leader']:.2f}/{lt['follower']:.2f} ms")
    for d in ("d1", "d2"):
        r = full["link"][d]["realised"]
        print(f"  {d} impaired: imposed p50 {r['imposed_delay_ms']['p50']:.2f} / achieved p50 "
              f"{r['achieved_delay_ms']['p50']:.2f} ms, KS {r['ks_distance']:.3f}; {r['counts']}")


def _fmt(p: dict) -> str:
    return f"p50 {p['p50']:.3f} / p99 {p['p99']:.3f} / max {p['max']:.3f} ms"


RT_PRIORITY = 10   # the SCHED_FIFO priority of the second real-time run, where the system allows it


def _print_realtime(m: dict, head: str, targets: str | None = None) -> None:
    """The timing of a real-time run; targets: the name under which its p99s enter the table."""
    for site in ("leader", "follower"):
        t = m["timing"][site]
        print(f"{head}, {site}: tick lateness {_fmt(t['tick_lateness_ms'])} (target p99 <= 1 ms), "
              f"overruns {t['overruns']}, drift {t['drift_ms']:.3f} ms (target <= 5 ms)")
    for d in ("d1", "d2"):
        link = m["link"][d]
        print(f"{head}, {d}: achieved - imposed delay {_fmt(link['delay_error_ms'])} "
              f"(target p99 <= 2 ms); sent {link['sent']}, delivered {link['delivered']}")
    if targets:
        _target(f"{targets}: delay error p99 (worst direction)",
                max(m["link"][d]["delay_error_ms"]["p99"] for d in ("d1", "d2")), 2.0, "ms")
        _target(f"{targets}: tick lateness p99 (worst site)",
                max(m["timing"][s]["tick_lateness_ms"]["p99"] for s in ("leader", "follower")), 1.0, "ms")


def _disk_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def bench_networked() -> None:
    """Real time, 100 s, twice: under the normal scheduler (as `teleop launch` runs by default),
    then, where the system allows it, with every process under SCHED_FIFO (--rt-priority); then
    lockstep, 100 s, and its equality with the in-process run."""
    from teleop.net import pacing

    with tempfile.TemporaryDirectory() as tmp:
        short = _launch("realtime", 10.0, Path(tmp))
        _print_realtime(short, "realtime 10 s, normal scheduler", targets="real time 10 s, normal scheduler")
        m = _launch("realtime", 100.0, Path(tmp))
        _print_realtime(m, "realtime 100 s, normal scheduler (secured: the default)",
                        targets="real time 100 s, normal scheduler")
        disk = _disk_mb(Path(tmp) / "realtime-100")
        cores = sum(p["cpu_s"] for p in m["processes"].values()) / 100.0
        print(f"realtime 100 s (what make demo runs): {disk:.0f} MB on disk (target <= 100 MB); the three processes "
              f"together {cores:.2f} core (target <= 0.6), "
              f"{1e6 * cores * 100.0 / m['link']['d1']['sent']:.0f} µs of CPU per tick")
        _target("make demo (100 s real time): disk written", disk, 100.0, "MB", ".0f")
        _target("real time: CPU of the three processes", cores, 0.6, "core")
        _print_realtime(_launch("realtime", 100.0, Path(tmp), insecure=True), "realtime 100 s, --insecure")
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
            _print_realtime(_launch("realtime", 100.0, Path(tmp), rt_priority=RT_PRIORITY),
                            f"realtime 100 s, SCHED_FIFO {RT_PRIORITY}")
        ls = _launch("lockstep", 100.0, Path(tmp))
        print(f"lockstep 100 s Test B s2: {ls['wall_s']:.1f} s wall including start-up (target <= 10 s)")
        _target("lockstep 100 s over Zenoh", ls["wall_s"], 10.0, "s", ".1f")
        import numpy as np

        rs = system.spec(scenario.load(SCENARIOS / "test_b.toml"), "s2", "B", None, 100.0)
        ref = runner.simulate(rs)
        got = np.load(Path(tmp) / "lockstep-100" / "trajectory.npz")
        differ = [k for k, v in ref.trajectory.items() if not np.array_equal(got[k], v, equal_nan=True)]
        same = not differ and ls["events"] == ref.metrics["events"]
        print(f"lockstep 100 s vs teleop simulate: {'bit-for-bit equal' if same else 'DIFFER in ' + ', '.join(differ or ['events'])}"
              f" ({len(ref.trajectory)} arrays, {rs.n_ticks} ticks)")


def _site_loop_cpu(site_name: str, rs, ticks: int, out: Path, sink) -> float:
    """CPU seconds per tick of a site's loop body: its exchange step (teleop/link/exchange.py) and its
    row recorder, with the Rerun sink attached if sink is not off. Process CPU time, so the
    recording's background threads count."""
    import numpy as np

    from teleop import recording
    from teleop.link import exchange
    from teleop.results import trajectory
    from teleop.site import outputs, sites

    site = sites.Leader(rs) if site_name == "leader" else sites.Follower(rs)
    out.mkdir(parents=True, exist_ok=True)
    rec = recording.open_recording(sink, "bench", out, site_name)
    log = recording.SiteLog(rec, site_name, site.columns, recording.Geometry.of(rs), rs.period_ns) if rec else None
    recorder = outputs.Recorder(out / "rows.f64", trajectory.records(outputs.FLUSH_ROWS, site.width),
                                 sink=log and log.rows, step=log and log.step)
    from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH

    arrived, held, used, ev, body = (np.zeros((1, exchange.ARRIVED_WIDTH)), np.zeros(BODY_WIDTH),
                                     np.empty(REMOTE_WIDTH), np.zeros(4), np.empty(BODY_WIDTH))
    prof = system.link(rs).delay(site.inbound).compiled()
    n_sub = rs.scenario.run.substeps
    h = rs.period_ns * 1e-9 / n_sub
    c0 = time.process_time()
    for j in range(ticks):
        t0 = exchange.tick_time(j, rs.period_ns)
        arrived[0, 0], arrived[0, 1] = j, t0
        site.step(arrived, 1, held, t0, h, n_sub, True, prof, 0.0, float(j), used, ev, recorder.row(), body)
        recorder.commit()
    recorder.close()
    if rec:
        rec.close()
    return (time.process_time() - c0) / ticks


def bench_recording(repeat: int, ticks: int = 20_000, duration_s: float = 10.0) -> None:
    """What the Rerun sink (saving) adds to a site's per-tick CPU time.

    - The site's per-tick CPU time: a networked site's whole loop (receive, supervise, tick,
      record, publish; `loop_cpu_s` in its meta.json), lockstep runs of duration_s, --rerun off.
    - The sink's share of it: the site's loop body (its tick and its row recorder, the same code)
      in this process, without and with the sink, interleaved; process CPU time, so the
      recording's own threads count. Measured there because the networked loop's CPU varies by
      tens of µs per tick from run to run on shared cores, more than the sink costs.
    The ratio is (loop + sink) / loop, median of repeat; the networked runs with the sink on are
    printed too (same measurement, with that noise)."""
    import json

    from teleop.apps.launch import launch
    from teleop.recording import RerunSink

    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s2", "B", None, duration_s)
    loop = {(site, mode): [] for site in ("leader", "follower") for mode in ("off", "save")}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat):
            for mode in ("off", "save"):
                out = Path(tmp) / f"{mode}-{k}"
                launch(rs, path, [], "lockstep", out, direct=False, force=False, progress=False, rerun=RerunSink(mode))
                for site in ("leader", "follower"):
                    meta = json.loads((out / site / "meta.json").read_text())
                    loop[site, mode].append(meta["loop_cpu_s"] / meta["rows"])
        body = system.spec(scenario.load(path), "s2", "B", None, ticks / 1000.0)
        for site in ("leader", "follower"):
            _site_loop_cpu(site, body, 1000, Path(tmp) / "warm", RerunSink("save"))  # kernels, imports
            off, on = [], []
            for k in range(repeat):
                off.append(_site_loop_cpu(site, body, ticks, Path(tmp) / f"{site}-off-{k}", RerunSink("off")))
                on.append(_site_loop_cpu(site, body, ticks, Path(tmp) / f"{site}-on-{k}", RerunSink("save")))
            sink = statistics.median(on) - statistics.median(off)
            whole = statistics.median(loop[site, "off"])
            print(f"rerun sink, {site}: site loop {whole * 1e6:.0f} us/tick CPU (lockstep, networked), "
                  f"the sink adds {sink * 1e6:.1f} us/tick (loop body {statistics.median(off) * 1e6:.1f} -> "
                  f"{statistics.median(on) * 1e6:.1f} us): ratio {(whole + sink) / whole:.3f} (target <= 1.10); "
                  f"networked with the sink: {statistics.median(loop[site, 'save']) * 1e6:.0f} us/tick; "
                  f"median of {repeat}")


def _round_trip_us(certdir: Path | None, n: int = 3000, warm: int = 300) -> tuple[float, float]:
    """Median and p99 [us] of a 100-byte state's round trip client -> router -> client, the router
    echoing from a Python subscriber (the proxy's path without the delay), plain or secured."""
    import threading

    from teleop.apps.launch import free_port
    from teleop.net import security, transport
    from teleop.net.keys import Keys

    k = Keys("bench")
    tls = (lambda name: security.TlsFiles.in_dir(certdir, name)) if certdir else (lambda name: None)
    ep = f"{'tls' if certdir else 'tcp'}/127.0.0.1:{free_port()}"
    router_conf = transport.make_config("router", listen=[ep], tls=tls("netem"),
                                        access=security.access_control(k) if certdir else None)
    with transport.Link(router_conf) as router, \
            transport.Link(transport.make_config("client", connect=[ep], tls=tls("leader"))) as site:
        raw, delivered = router.subscribe(k.raw("leader")), router.publisher(k.delivered("leader"))
        inbox, outlet = site.subscribe(k.delivered("leader")), site.publisher(k.raw("leader"))
        outlet.wait_matched(2.0)
        delivered.wait_matched(2.0)
        done = threading.Event()

        def echo() -> None:
            while not done.is_set():
                item = raw.get(timeout_s=0.1)
                if item is not None:
                    delivered.put(item.payload)

        echoer = threading.Thread(target=echo)
        echoer.start()
        times = []
        try:
            for _ in range(warm + n):
                t0 = time.perf_counter_ns()
                outlet.put(bytes(100))
                if inbox.get(timeout_s=1.0) is None:
                    raise RuntimeError("round trip lost")
                times.append(time.perf_counter_ns() - t0)
        finally:
            done.set()
            echoer.join()
    rtt = sorted(times[warm:])
    return statistics.median(rtt) * 1e-3, rtt[int(0.99 * len(rtt))] * 1e-3


def bench_tls(duration_s: float = 10.0, pairs: int = 2) -> None:
    """What --secure (TLS on every link, mutual certificates, the router's access rules) costs in
    real time: plain and secured runs of Test B s2 alternated `pairs` times (the host's load drifts),
    the same timing figures, the median of each; then the bare round trip through a router."""
    from teleop.net import certs

    runs: dict[str, list[dict]] = {"plain": [], "TLS": []}
    with tempfile.TemporaryDirectory() as tmp:
        certs.create(Path(tmp) / "certs")
        for k in range(pairs):
            runs["plain"].append(_launch("realtime", duration_s, Path(tmp) / f"{k}", insecure=True))
            runs["TLS"].append(_launch("realtime", duration_s, Path(tmp) / f"{k}", secure=Path(tmp) / "certs"))

    def median(kind: str, get) -> float:
        return statistics.median(get(m) for m in runs[kind])

    head = f"realtime {duration_s:g} s x {pairs}, plain -> TLS"
    for site in ("leader", "follower"):
        a, b = (median(kind, lambda m: m["timing"][site]["tick_lateness_ms"]["p99"]) for kind in runs)
        print(f"{head}, {site}: tick lateness p99 {a:.3f} -> {b:.3f} ms ({b - a:+.3f} ms)")
    for d in ("d1", "d2"):
        a50, b50 = (median(kind, lambda m: m["link"][d]["delay_error_ms"]["p50"]) for kind in runs)
        a99, b99 = (median(kind, lambda m: m["link"][d]["delay_error_ms"]["p99"]) for kind in runs)
        print(f"{head}, {d}: delay error p50 {a50:.3f} -> {b50:.3f} ms ({b50 - a50:+.3f}), "
              f"p99 {a99:.3f} -> {b99:.3f} ms ({b99 - a99:+.3f})")
    for name in runs["plain"][0]["processes"]:
        a, b = (median(kind, lambda m: m["processes"][name]["cpu_s"]) for kind in runs)
        print(f"{head}, {name}: CPU {a:.1f} -> {b:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        certs.create(Path(tmp), ["netem", "leader"])
        trips = {"plain": [], "TLS": []}
        for _ in range(pairs):
            trips["plain"].append(_round_trip_us(None))
            trips["TLS"].append(_round_trip_us(Path(tmp)))
    (a50, a99), (b50, b99) = ((statistics.median(t[0] for t in trips[kind]), statistics.median(t[1] for t in trips[kind]))
                              for kind in trips)
    print(f"round trip site -> router -> site, plain -> TLS: median {a50:.0f} -> {b50:.0f} us ({b50 - a50:+.0f}), "
          f"p99 {a99:.0f} -> {b99:.0f} us ({b99 - a99:+.0f})")


def bench_host(seconds: float = 5.0) -> None:
    """What this host gives a lone real-time loop right now: the reference for the real-time tails
    (one 1 kHz loop paced like a site's, teleop.net.pacing, nothing else of ours running)."""
    from teleop.net import pacing

    pacing.tighten_timer_slack()
    n = int(seconds * 1000)
    start = time.perf_counter_ns() + 10_000_000
    late = sorted(pacing.pace(start + j * 1_000_000) for j in range(n))
    RESULTS.append(("host: a lone paced loop, lateness p99 (reference)", f"{late[int(0.99 * n)] * 1e-6:.2f} ms", "-",
                    True))
    print(f"host: a lone 1 kHz paced loop, {seconds:g} s: lateness p50 {late[n // 2] * 1e-6:.3f} / "
          f"p99 {late[int(0.99 * n)] * 1e-6:.3f} / max {late[-1] * 1e-6:.3f} ms")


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
            got["m"] = _launch(clock, duration_s, tmp, level=level, tag=f"-{level}")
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
            _launch("lockstep", level_s, Path(tmp), level=level, tag=f"-{level}")
            per_min = _disk_mb(Path(tmp) / f"lockstep-{level_s:g}-{level}") * 60.0 / level_s
            print(f"soak: record {level}, lockstep {level_s:g} s: {per_min:.2f} MB of disk per minute")
        for clock, duration_s in (("lockstep", lockstep_s), ("realtime", realtime_s)):
            m, samples, assembling = _soak_run(clock, duration_s, Path(tmp), "control")
            disk = _disk_mb(Path(tmp) / f"{clock}-{duration_s:g}-control")
            print(f"soak: {clock} {duration_s:g} s (record control) in {m['wall_s']:.0f} s wall: "
                  f"{disk:.1f} MB on disk, {disk * 60.0 / duration_s:.2f} MB per minute")
            for name, series in samples.items():
                growth = _growth_mb(series)
                if name != "launch" and growth is not None:
                    _target(f"soak {clock} {duration_s:g} s: {name} RSS growth after the first minute", growth,
                            SOAK_GROWTH_MB, "MB", ".1f")
                print(f"soak: {clock} {name} RSS [MB] every {SOAK_SAMPLE_S:g} s: "
                      + " ".join(f"{mb:.0f}" for _, mb in series))
            base = samples["launch"][0][1]
            print(f"soak: {clock} launcher: {base:.0f} MB at the start, {assembling:.0f} MB at most while it assembled")
            if clock == "realtime":
                ref = _launch("realtime", reference_s, Path(tmp), level="control", tag="-control")
                (e_long, l_long), (e_ref, l_ref) = _tails(m), _tails(ref)
                print(f"soak: real time {duration_s:g} s against {reference_s:g} s: delay error p99 {e_long:.3f} against "
                      f"{e_ref:.3f} ms, tick lateness p99 {l_long:.3f} against {l_ref:.3f} ms")
                RESULTS.append((f"soak real time {duration_s:g} s: delay error p99 against {reference_s:g} s",
                                f"{e_long:.3f} ms", f"<= {e_ref:.3f} ms", e_long <= e_ref))
                RESULTS.append((f"soak real time {duration_s:g} s: tick lateness p99 against {reference_s:g} s",
                                f"{l_long:.3f} ms", f"<= {l_ref:.3f} ms", l_long <= l_ref))


GROUPS = ("inprocess", "startup", "tick", "floor", "schemes", "sweep", "study", "networked", "recording", "tls", "flood",
          "impairments", "soak")
DOCS_BEGIN = "<!-- bench:begin -->"
DOCS_END = "<!-- bench:end -->"


FLOOD_HZ = 10_000


def _flood(endpoint: str, key: str, rate_hz: int, stop, sent: list, ready) -> None:
    """Garbage (random bytes of 1..200) on key at rate_hz, in batches each millisecond."""
    from teleop.net import transport

    with transport.Link(transport.make_config("client", [endpoint], (), connect_timeout_ms=20_000)) as link:
        out = link.publisher(key, block=False)
        ready.set()
        per_ms, rng, next_t = max(1, rate_hz // 1000), np.random.default_rng(13), time.perf_counter()
        while not stop.is_set():
            for n in rng.integers(1, 200, per_ms):
                out.put(os.urandom(int(n)))
            sent[0] += per_ms
            next_t += 1e-3
            time.sleep(max(0.0, next_t - time.perf_counter()))


def bench_flood(duration_s: float = 20.0, rate_hz: int = FLOOD_HZ) -> dict:
    """Real time under a flood of garbage at rate_hz on the follower's inbound key (an --insecure
    run, where anyone may put there; a secured run admits no one but the proxy), beside the same
    run without it: the sites' tick lateness, what the rate limit dropped, the link's safe stops."""
    import threading

    from teleop.apps.launch import free_port
    from teleop.net.keys import Keys

    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for flood in (False, True):
            port, run_id = free_port(), f"flood{int(flood)}"
            stop, ready, sent = threading.Event(), threading.Event(), [0]
            flooder = threading.Thread(target=_flood, args=(f"tcp/127.0.0.1:{port}", Keys(run_id).delivered("follower"),
                                                            rate_hz, stop, sent, ready), daemon=True)
            if flood:
                flooder.start()
            try:
                m = _launch("realtime", duration_s, Path(tmp), insecure=True, port=port, run_id=run_id)
            finally:
                stop.set()
                if flood:
                    flooder.join(timeout=10)
            meta = json.loads((Path(tmp) / f"realtime-{duration_s:g}-insecure-{run_id}" / "follower" / "meta.json")
                              .read_text())
            head = f"flood {rate_hz / 1000:g} kHz garbage on the follower's inbound key" if flood else "same run, no flood"
            for site in ("leader", "follower"):
                t = m["timing"][site]
                print(f"{head}, {site}: tick lateness {_fmt(t['tick_lateness_ms'])}, overruns {t['overruns']}, "
                      f"safe stops {m['supervision'][site]['safe_stops']}")
            print(f"{head}: sent {sent[0]}, follower rate-limited {meta['rate_limited']}, rejected {meta['rejected']}, "
                  f"follower CPU {m['processes']['follower']['cpu_s']:.1f} s over {duration_s:g} s")
            rows[flood] = {"metrics": m, "meta": meta, "sent": sent[0]}
    return rows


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
    p.add_argument("--docs", type=Path, metavar="PAGE",
                   help=f"also write the figures into PAGE between the lines {DOCS_BEGIN!r} and {DOCS_END!r}")
    args = p.parse_args(argv)
    if args.docs is not None:
        try:
            page = args.docs.read_text()
        except OSError as exc:
            print(f"bench: error: --docs {args.docs}: cannot read ({exc.strerror})", file=sys.stderr)
            return 2
        if DOCS_BEGIN not in page or DOCS_END not in page:
            print(f"bench: error: --docs {args.docs}: no {DOCS_BEGIN!r} ... {DOCS_END!r} block to fill", file=sys.stderr)
            return 2
        lines = io.StringIO()
        with contextlib.redirect_stdout(_Tee(sys.stdout, lines)):
            rc = _run(args)
        head, rest = page.split(DOCS_BEGIN, 1)
        tail = rest.split(DOCS_END, 1)[1]
        stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        write_text_atomic(args.docs, f"{head}{DOCS_BEGIN}\n`make bench`, {stamp}, on {os.cpu_count()} cores:\n\n```text\n"
                                     f"{lines.getvalue()}```\n{DOCS_END}{tail}")
        return rc
    return _run(args)


class _Tee(io.TextIOBase):
    """Writes to both streams (the terminal and the page's block)."""

    def __init__(self, *streams):
        self.streams = streams

    def write(self, text: str) -> int:
        for s in self.streams:
            s.write(text)
        return len(text)

    def flush(self) -> None:
        for s in self.streams:
            s.flush()


def _run(args) -> int:
    only = set(args.only or GROUPS)
    steal0 = cpu_ticks()
    bench_host()
    if "inprocess" in only:
        bench_inprocess(args.repeat)
    if "startup" in only:
        bench_startup(args.repeat)
    if "tick" in only:
        from teleop.apps.tickprofile import bench_tick

        bench_tick(args.repeat)
    if "floor" in only:
        from teleop.apps.zenohfloor import bench_floor

        bench_floor()
    if "schemes" in only:
        bench_schemes(args.repeat)
    if "sweep" in only:
        bench_sweep(args.jobs)
    if "study" in only:
        bench_study(args.jobs, args.study_duration)
        bench_short_runs(args.jobs)
    if "networked" in only:
        bench_networked()
    if "recording" in only:
        bench_recording(args.repeat)
    if "tls" in only:
        bench_tls()
    if "flood" in only:
        bench_flood()
    if "impairments" in only:
        bench_impairments()
    if "soak" in only:
        bench_soak(args.soak_lockstep, args.soak_realtime)
    steal1 = cpu_ticks()
    if steal0 and steal1 and steal1[1] > steal0[1]:
        print(f"host: CPU steal during the bench {100 * (steal1[0] - steal0[0]) / (steal1[1] - steal0[1]):.1f} % "
              f"(time the hypervisor gave this machine's CPUs to others)")
    print_targets()
    return 0


if __name__ == "__main__":
    sys.exit(main())
