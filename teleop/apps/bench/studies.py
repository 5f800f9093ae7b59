"""The study groups: `sweep` (Test C through `teleop sweep`'s run_sweep in a process of its own) and
`study` (Test C through the sweep's old pool and the Dask study engine; short runs sharing tasks)."""

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from teleop.apps.bench.table import SCENARIOS, target
from teleop.config import scenario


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
    target(f"Test C, {n_runs} runs of {length:g} s on {jobs} workers", wall, 12.0, "s", ".1f")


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
    proc = subprocess.run([sys.executable, "-c", f"from teleop.apps.bench.studies import _dask_once; "
                           f"_dask_once({jobs}, {duration_s!r}, {seeds}, {one_per_task})"],
                          capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.splitlines()[-1])


def bench_short_runs(jobs: int, duration_s: float = 0.5, seeds: int = 10) -> None:
    """A study of many short runs (Test C's cases and schemes, `seeds` seeds, duration_s each):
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
