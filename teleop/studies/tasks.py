"""Runs as Dask tasks (the only dask.distributed user): the cluster, the runs cut into tasks (a run
of 100 s is a task, short runs share one: `batches`), the rows.

By default a LocalCluster on this machine: one worker process per CPU it may use, one thread each
(a run is one compiled call holding its core). `--cluster tcp://HOST:8786` submits to a running scheduler
instead (`dask scheduler` and `dask worker`, or the Compose profile `study`); its workers need only
the project installed. Each worker process loads the compiled kernels once (the warm-up, also done
by a worker's first task if it joined late) and keeps them for every run it is given; the Numba
cache on disk (teleop.kernels.jit) means "load", not "compile", after the first time on a host.

A task returns its row, never raises: a run that fails is a row with its error and no metrics.
"""

import dataclasses
import logging
import os
import pickle
import socket
import tempfile
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from teleop import host
from teleop.config.system import RunSpec
from teleop.errors import UserError
from teleop.results.report import run_metadata
from teleop.runners.concurrency import concurrently

_warm = False
WARM_DURATION_S = 0.01   # the warm-up run: long enough to call every kernel


class ClusterError(UserError):
    """No Dask scheduler at the address, or no worker joined it."""


def warm_up(rs: RunSpec) -> str:
    """Load (or compile) every kernel in this worker process, once; returns the worker's name."""
    global _warm
    if not _warm:
        from teleop.runners import inprocess as runner

        runner.simulate(dataclasses.replace(rs, duration_s=WARM_DURATION_S))
        _warm = True
    return worker_name()


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _metric(metrics: dict, name: str):
    value = metrics
    for part in name.split("."):
        value = value[part]
    return None if value is None else float(value)


def run_task(index: int, run_id: str, point: dict, rs: RunSpec, metrics: tuple[str, ...]) -> dict:
    """One run: its row (axis values, metadata, metrics, wall time, worker, error)."""
    from teleop.results.metrics import STOPPING_KEYS, stopping
    from teleop.runners import inprocess as runner

    warm_up(rs)
    row = {"run": index, "run_id": run_id, **point}
    for key, value in run_metadata(rs).items():
        row.setdefault(key, value)
    groups = {name.split(".")[0] for name in metrics}
    t0 = time.perf_counter()
    try:
        # the id its Run.network was keyed with; the reports only for a metric of theirs
        result = runner.simulate(rs, runner.SIMULATE_RUN_ID, reports=bool(groups & set(runner.REPORTS)))
        found = dict(result.metrics)
        if groups & set(STOPPING_KEYS):
            found.update(stopping(result.trajectory, rs.period_ns * 1e-9))
        for name in metrics:
            row.setdefault(name, _metric(found, name))
        row["error"] = None
    except Exception as exc:  # the study goes on; the row says why this run failed
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t0
    row["worker"] = worker_name()
    return row


# A local worker's heap is set by its forkserver (teleop.studies.heap). Dask's nanny would also
# set MALLOC_TRIM_THRESHOLD_ in the process that starts the local cluster
# (distributed.nanny.pre-spawn-environ), and from there in whatever that process starts next.
LOCAL_WORKER_ENV = {"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}
WARM_ENV = "TELEOP_STUDY_WARM"
PRELOAD = ["teleop.studies.forkwarm"]   # the forkserver's one preload, which sets the heap before it imports the rest
CONNECT_S = 8.0   # how long --cluster waits for its scheduler


def _nanny_environ() -> dict[str, str]:
    """What Dask's nanny puts in os.environ before it starts the first worker process, and so in
    the forkserver's (distributed.nanny.pre-spawn-environ, with LOCAL_WORKER_ENV: one thread for
    each numerical library, ...; PYTHONHASHSEED fixed where unset, as the nanny fixes it, so that
    every worker hashes alike), read from Dask's configuration without importing distributed: its
    defaults are its distributed.yaml, which distributed.config loads the same way on import."""
    import importlib.util

    import dask.config
    import yaml

    if "distributed" not in sys.modules:   # which loaded them
        origin = importlib.util.find_spec("distributed").origin
        dask.config.update_defaults(yaml.safe_load((Path(origin).parent / "distributed.yaml").read_text()))
    with dask.config.set(LOCAL_WORKER_ENV):   # (get gives the config's own dict, which leaving this restores)
        env = {k: os.environ.get(k, str(v)) for k, v in dask.config.get("distributed.nanny.pre-spawn-environ").items()
               if v is not None}
    if env.get("PYTHONHASHSEED") in (None, "0"):
        env["PYTHONHASHSEED"] = "6640"   # the nanny's value
    return env


def _fork_warm(rs: RunSpec | None) -> str | None:
    """Local workers are forked from a forkserver that has set their heap (teleop.studies.heap),
    imported the project and run `rs` briefly (teleop.studies.forkwarm), so each starts with the
    kernels loaded instead of importing and loading them itself. The forkserver starts with the
    first cluster of a process, here, before this process imports Dask's distributed (~0.3 s, the
    forkserver importing it meanwhile), with the environment the nanny gives the workers
    (`_nanny_environ`); later clusters reuse it. Returns the warm-up file, to remove once the
    cluster is up (the forkserver reads it as it starts)."""
    import multiprocessing.forkserver

    path = None
    if rs is not None:
        fd, path = tempfile.mkstemp(prefix="teleop-warm-", suffix=".pickle")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(dataclasses.replace(rs, duration_s=WARM_DURATION_S), fh)
        os.environ[WARM_ENV] = path
    try:
        os.environ.update(_nanny_environ())
        multiprocessing.get_context("forkserver").set_forkserver_preload(PRELOAD)
        multiprocessing.forkserver.ensure_running()
    except BaseException:
        os.environ.pop(WARM_ENV, None)
        if path:
            Path(path).unlink(missing_ok=True)
        raise
    return path


def _versions(message: str) -> str:
    """Dask's version-mismatch table as one line (a Python patch release apart is harmless: the
    runs are pickled by protocol, the kernels compiled where they run)."""
    rows = [[c.strip() for c in line.strip().strip("|").split("|")] for line in message.splitlines()
            if line.strip().startswith("|")]
    if len(rows) < 2:
        return _first_line(Exception(message))
    head = rows[0]
    return "versions differ: " + "; ".join(
        f"{row[0]} " + ", ".join(f"{h.lower()} {v}" for h, v in zip(head[1:], row[1:]) if v != "None")
        for row in rows[1:])


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def default_workers() -> int:
    """A local cluster's workers unless told: one per CPU this process may use (its affinity and
    its cgroup's quota, a container's --cpus: teleop.host.usable_cpus), at least one."""
    return max(1, int(host.usable_cpus()))


MEANWHILE = "teleop-study-meanwhile"   # the thread connect's `meanwhile` runs in


def _beside(call: Callable[[], object], meanwhile: Callable[[], object] | None) -> None:
    """call(), with meanwhile() in a thread of its own beside it (concurrently: both waited for,
    the first error raised)."""
    concurrently([call] + ([meanwhile] if meanwhile else []), 2, MEANWHILE)


@contextmanager
def connect(address: str | None, workers: int | None, warm: RunSpec | None = None,
            join_timeout_s: float = 60.0, meanwhile: Callable[[], object] | None = None) -> Iterator:
    """A Dask Client: to the scheduler at `address`, or to a new LocalCluster of `workers`
    processes (default: `default_workers`), forked from a process that has loaded the kernels on `warm`.
    meanwhile: what this process does while the cluster starts, in a thread of its own (the
    imports of a study's figures: the cluster's processes import and load in parallel)."""
    if workers is not None and workers < 1:
        raise ClusterError(f"--workers must be ≥ 1, got {workers}")
    if address is None:
        path = _fork_warm(warm)
        try:
            import dask
            from dask.distributed import Client, LocalCluster
            from distributed.utils import get_mp_context

            dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"})
            get_mp_context().set_forkserver_preload(PRELOAD)   # over Dask's list, for a forkserver started again
            cluster = None

            def start() -> None:
                nonlocal cluster
                with dask.config.set(LOCAL_WORKER_ENV):
                    cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                                           processes=True, dashboard_address=":0",
                                           # a worker whose heartbeat meets the scheduler's shutdown logs a
                                           # traceback at ERROR; a run's own failure is its row's error
                                           silence_logs=logging.CRITICAL)

            try:
                _beside(start, meanwhile)
            except BaseException:
                if cluster is not None:   # up, but what this process did meanwhile failed
                    cluster.close()
                raise
        finally:
            os.environ.pop(WARM_ENV, None)
            if path:
                Path(path).unlink(missing_ok=True)
        try:
            with Client(cluster) as client:
                yield client
        finally:
            cluster.close()
        return
    from dask.distributed import Client

    # A scheduler that is starting (a Compose one just `up`: Docker's proxy accepts and closes
    # before it listens) is waited for, up to CONNECT_S.
    deadline = time.monotonic() + CONNECT_S
    while True:
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                client = Client(address, timeout="3s")
            break
        except ValueError as exc:
            raise ClusterError(f"--cluster {address}: {_first_line(exc)}") from None
        except (OSError, TimeoutError) as exc:
            if time.monotonic() > deadline:
                raise ClusterError(f"--cluster {address}: no Dask scheduler reachable ({_first_line(exc)})") from None
            time.sleep(0.5)
    for w in caught:
        print(f"--cluster {address}: note: {_versions(str(w.message))}", file=sys.stderr)
    def joined() -> None:
        try:
            client.wait_for_workers(workers or 1, timeout=join_timeout_s)
        except (TimeoutError, OSError) as exc:
            raise ClusterError(f"--cluster {address}: fewer than {workers or 1} workers joined the scheduler "
                               f"within {join_timeout_s:g} s ({_first_line(exc)})") from None

    try:
        _beside(joined, meanwhile)   # an error of meanwhile is its own, not the scheduler's
        yield client
    finally:
        client.close()


def warm_workers(client, rs: RunSpec) -> int:
    """The kernels loaded in every worker, all at once, before the first run (so that a run's
    wall time is its own); the number of workers."""
    return len(client.run(warm_up, rs))


# Short runs share a task: the scheduler costs each task milliseconds of a worker's time (the
# bench's `ms per empty task`: 7 on a quiet 2-core host), as much as a run of a few simulated
# seconds. The runs come in units: a run alone, or the runs that share a network (the link's
# decisions, which a worker keeps: spec.Run.network), so that one worker decides it once (Test C's
# three schemes of a case and seed, five runs apart in the study's order, were decided on both
# workers: 62 decisions of 35 networks, ~0.06 s each). A task holds consecutive units, in the
# order of their first runs, until they simulate TASK_SIMULATED_S together (a unit that would take
# it past that starts a task of its own, so a unit that long is a task alone), and at most `most`
# runs, so that the runs make TASKS_PER_WORKER tasks per worker and the last ones still spread
# over every worker. A unit of more runs than `most` is cut into even parts; units of `most` runs
# may make fewer tasks (Test C with one seed on two workers: `most` 3, its 7 networks 7 tasks).
# The last units, one per worker, that simulate more than TASK_SIMULATED_S are cut into their runs,
# which then pack as single runs do, so that the workers finish within about a run of each other,
# not a unit: Test C's units of three 100 s runs had one of two workers idle for up to one unit's
# time at the end (0.36 s of 9.8 s measured); the cost is that both workers may decide those
# units' networks.
TASK_SIMULATED_S = 20.0
TASKS_PER_WORKER = 4


def batches(runs: list, workers: int, key=None) -> list[list]:
    """The runs cut into the tasks that carry them (see TASK_SIMULATED_S). key(run): what the runs
    that share a network have in common (None: no run shares one)."""
    most = max(1, -(-len(runs) // (TASKS_PER_WORKER * max(1, workers))))   # runs per task, at most
    units: dict = {}
    for i, run in enumerate(runs):
        units.setdefault(i if key is None else key(run), []).append(run)
    out, task, simulated = [], [], 0.0
    tail = len(units) - max(1, workers)   # the units from here on end the study
    for u, unit in enumerate(units.values()):
        n_parts = -(-len(unit) // most)
        if u >= tail and sum(run.spec.duration_s for run in unit) > TASK_SIMULATED_S:
            n_parts = len(unit)
        for k in range(n_parts):
            part = unit[k * len(unit) // n_parts:(k + 1) * len(unit) // n_parts]
            length = sum(run.spec.duration_s for run in part)
            if task and (simulated + length > TASK_SIMULATED_S or len(task) + len(part) > most):
                out.append(task)
                task, simulated = [], 0.0
            task += part
            simulated += length
    if task:
        out.append(task)
    return out


def run_tasks(batch: list[tuple], metrics: tuple[str, ...]) -> list[dict]:
    """The runs of one task, one after the other: their rows (run_task's (index, run_id, point, rs))."""
    return [run_task(index, run_id, point, rs, metrics) for index, run_id, point, rs in batch]


def execute(client, runs, metrics: tuple[str, ...], axis_cells, workers: int = 1) -> Iterator[dict]:
    """Submit the runs, short ones several to a task (`batches`, over `workers`); yield their rows
    as their tasks finish. axis_cells(run) gives a run's axis columns."""
    from dask.distributed import as_completed

    tasks = batches(list(runs), workers, key=lambda run: run.network)
    futures = [client.submit(run_tasks, [(r.index, r.run_id, axis_cells(r), r.spec) for r in task], metrics,
                             key=f"runs-{task[0].index}-{len(task)}-{task[0].run_id}", pure=False) for task in tasks]
    of = {fut.key: task for fut, task in zip(futures, tasks)}
    # with_results: each result comes with its completion, no second round trip to fetch it
    for fut, result in as_completed(futures, with_results=True, raise_errors=False):
        if fut.status == "error":   # the worker died under it, or the task could not be sent
            exc = result[1] if isinstance(result, tuple) else result
            for run in of[fut.key]:
                yield {"run": run.index, "run_id": run.run_id, **axis_cells(run), **run_metadata(run.spec),
                       "error": f"{type(exc).__name__}: {_first_line(exc)}", "wall_s": None, "worker": None}
        else:
            yield from result
        fut.release()


def _empty(i: int) -> int:
    return i


def empty_task_wall(client, n: int) -> float:
    """Wall seconds per empty task submitted and gathered one by one as they complete, as runs are."""
    from dask.distributed import as_completed

    client.gather(client.map(_empty, range(-50, 0), pure=False))   # every worker up and connected
    t0 = time.perf_counter()
    for fut in as_completed(client.map(_empty, range(n), pure=False)):
        fut.result()
    return (time.perf_counter() - t0) / n
