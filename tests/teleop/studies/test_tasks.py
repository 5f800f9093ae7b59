"""How a study's runs are cut into Dask tasks: short runs share one, long ones go alone."""

import ast
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from cluster import given_back_by_trim, resident_after_freeing
from teleop.studies import heap, tasks


def _runs(*durations: float) -> list:
    return [SimpleNamespace(index=i, spec=SimpleNamespace(duration_s=d)) for i, d in enumerate(durations)]


def _flat(batches: list[list]) -> list[int]:
    return [r.index for b in batches for r in b]


def test_runs_of_100_s_are_a_task_each():
    runs = _runs(*[100.0] * 105)
    assert [len(b) for b in tasks.batches(runs, 2)] == [1] * 105


def test_short_runs_share_tasks_up_to_the_simulated_time_of_one():
    runs = _runs(*[5.0] * 400)
    got = tasks.batches(runs, 2)
    assert [len(b) for b in got] == [4] * 100   # 20 s of simulated time each
    assert _flat(got) == list(range(400))       # every run once, in order


def test_a_few_runs_still_spread_over_every_worker():
    runs = _runs(*[0.5] * 24)
    got = tasks.batches(runs, 2)
    assert len(got) == 8 and [len(b) for b in got] == [3] * 8   # TASKS_PER_WORKER tasks per worker
    assert [len(b) for b in tasks.batches(_runs(0.5, 0.5), 4)] == [1, 1]


def test_a_long_run_among_short_ones_is_a_task_alone():
    got = tasks.batches(_runs(1.0, 30.0, 2.0, 2.0, 100.0, 1.0, 19.0, 1.0), 1)
    assert [[r.index for r in b] for b in got] == [[0], [1], [2, 3], [4], [5, 6], [7]]


@pytest.mark.parametrize("workers", [0, 1, 8])
def test_no_runs_no_tasks(workers):
    assert tasks.batches([], workers) == []
    assert tasks.batches([], workers, key=lambda run: 0) == []


def _keyed(durations: list[float], keys: list) -> list:
    return [SimpleNamespace(index=i, spec=SimpleNamespace(duration_s=d), net=k)
            for i, (d, k) in enumerate(zip(durations, keys))]


def test_runs_that_share_a_network_are_one_task_whatever_their_length():
    """Test C's order: case × scheme × seed; a network is a case and a seed, its three schemes
    five runs apart. Each network's runs become one task, in the order of its first run, but the
    last network of each worker's, whose runs are tasks of their own."""
    keys = [(case, seed) for case in range(7) for scheme in range(3) for seed in range(5)]
    runs = _keyed([100.0] * 105, keys)
    got = tasks.batches(runs, 2, key=lambda run: run.net)
    assert [len(task) for task in got] == [3] * 33 + [1] * 6
    assert all(len({r.net for r in task}) == 1 for task in got)
    assert list(dict.fromkeys(task[0].net for task in got)) == list(dict.fromkeys(keys))
    assert sorted(_flat(got)) == list(range(105))


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_the_last_long_units_are_cut_into_their_runs_one_per_worker(workers):
    runs = _keyed([30.0] * 120, [k // 3 for k in range(120)])   # 40 networks of 3 runs of 30 s
    got = tasks.batches(runs, workers, key=lambda run: run.net)
    assert [len(task) for task in got] == [3] * (40 - workers) + [1] * (3 * workers)
    short = _keyed([1.0] * 120, [k // 3 for k in range(120)])   # 3 s a unit: nothing to even out
    assert all(len(task) > 1 for task in tasks.batches(short, workers, key=lambda run: run.net))


def test_short_runs_of_one_network_share_tasks_up_to_the_most_a_task_holds():
    runs = _keyed([1.0] * 40, [0] * 20 + [1] * 20)
    got = tasks.batches(runs, 2, key=lambda run: run.net)
    assert [len(b) for b in got] == [5] * 8          # 40 runs over at least 4 tasks per worker
    assert _flat(got) == list(range(40))


def test_units_of_different_networks_pack_as_single_runs_do():
    runs = _keyed([2.0] * 6, ["a", "b", "a", "c", "b", "c"])
    got = tasks.batches(runs, 1, key=lambda run: run.net)
    assert [[r.index for r in b] for b in got] == [[0, 2], [1, 4], [3, 5]]   # most = 2 runs per task
    assert [[r.index for r in b] for b in tasks.batches(_keyed([1.0] * 3, "xyz"), 1, key=lambda r: r.net)] \
        == [[0], [1], [2]]


def test_a_unit_of_more_runs_than_a_task_holds_is_cut_into_even_parts():
    runs = _keyed([1.0] * 16, [0] * 5 + list(range(1, 12)))
    got = tasks.batches(runs, 1, key=lambda run: run.net)      # at most 4 runs per task
    assert [[r.index for r in b] for b in got] == [[0, 1], [2, 3, 4, 5], [6, 7, 8, 9], [10, 11, 12, 13], [14, 15]]


def test_the_network_of_a_test_c_run_is_its_case_and_seed():
    """spec.Run.network, which the tasks group by: the schemes of a case and seed share one;
    another seed or case does not."""
    from pathlib import Path

    from teleop.studies import spec
    from teleop.studies.sweep import study

    st = study(Path(__file__).resolve().parents[3] / "scenarios" / "test_c.toml", [], 2, 1.0)
    runs = spec.resolve(st)
    by_key: dict = {}
    for run in runs:
        point = dict(run.point)
        by_key.setdefault(run.network, set()).add((point["case"], point["seed"]))
    assert len(by_key) == len(runs) // len(st.axes[1].values) and all(len(v) == 1 for v in by_key.values())


def _environ(name: str) -> str | None:
    return os.environ.get(name)


def test_a_local_worker_is_not_given_the_nanny_s_trim_threshold():
    """Dask's nanny would set MALLOC_TRIM_THRESHOLD_ (tasks.LOCAL_WORKER_ENV), in the worker and in
    the process that starts the cluster."""
    with tasks.connect(None, 1) as client:
        assert set(client.run(_environ, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
    assert os.environ.get("MALLOC_TRIM_THRESHOLD_") is None


def _forkserver_environ() -> dict[str, str]:
    """The environment a worker's parent, the forkserver, started with."""
    raw = Path(f"/proc/{os.getppid()}/environ").read_bytes()
    return dict(item.decode().split("=", 1) for item in raw.split(b"\0") if b"=" in item)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc")
def test_the_forkserver_gets_the_environment_the_nanny_gives_a_worker(tmp_path):
    """The forkserver starts before Dask is imported (tasks._fork_warm), with what Dask's nanny
    would have set before it started the first worker: the same as a Nanny's (its numerical
    libraries read theirs as the forkserver imports them, before any worker exists)."""
    import dask
    from distributed import Nanny

    with dask.config.set(tasks.LOCAL_WORKER_ENV):
        expected = Nanny("tcp://127.0.0.1:1", local_directory=str(tmp_path)).pre_spawn_env
    assert tasks._nanny_environ() == expected and expected["OPENBLAS_NUM_THREADS"] == "1"
    with tasks.connect(None, 2) as client:
        for env in client.run(_forkserver_environ).values():
            assert {name: env.get(name) for name in expected} == expected
            assert "MALLOC_TRIM_THRESHOLD_" not in env


def test_a_cluster_whose_meanwhile_fails_is_closed():
    from distributed.core import Status
    from distributed.deploy.spec import SpecCluster

    def broken() -> None:
        raise ValueError("no module named matplotlib")

    with pytest.raises(ValueError, match="matplotlib"):
        with tasks.connect(None, 1, meanwhile=broken):
            pass
    assert all(c.status == Status.closed for c in list(SpecCluster._instances))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's heap")
def test_hold_sets_every_parameter_of_the_heap():
    """This host's glibc (2.35 or later) takes every value of heap.WORKER_HEAP (in a process of its
    own: the heap stays set)."""
    out = subprocess.run([sys.executable, "-c", "from teleop.studies import heap; print(heap.hold())"],
                         capture_output=True, text=True, check=True).stdout
    assert ast.literal_eval(out) == heap.WORKER_HEAP


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's heap")
def test_a_local_worker_keeps_what_its_runs_free_for_the_next():
    """heap.WORKER_HEAP, set by the forkserver the workers are forked from: an array of 48 MB (a
    record of a run of a few minutes) stays in the heap of a worker's task thread once freed, where
    glibc's defaults, as in this process, give it back at once (and the next run faults it in
    again)."""
    assert resident_after_freeing(48) < 8
    with tasks.connect(None, 1) as client:
        assert client.submit(resident_after_freeing, 48, pure=False).result() >= 40
        assert client.submit(given_back_by_trim, pure=False).result() >= 40   # docs/studies.md's way back


def test_the_compose_workers_keep_the_same_heap():
    """docker-compose.yml's workers have heap.WORKER_HEAP in their environment (the nanny sets its
    pre-spawn environment before it starts the worker's interpreter, whose glibc reads it), and
    docs/studies.md gives a worker of one's own cluster the same."""
    root = Path(__file__).parents[3]
    for name in ("docker-compose.yml", "docs/studies.md"):
        found = re.findall(r'^\s+DASK_DISTRIBUTED__NANNY__PRE_SPAWN_ENVIRON(?:: |=)"(.*)"$',
                           (root / name).read_text(), re.MULTILINE)
        assert [ast.literal_eval(env) for env in found] == [heap.WORKER_HEAP], name


def test_what_a_study_does_meanwhile_runs_beside_the_body_and_raises_there():
    import threading

    started, body_done = threading.Event(), threading.Event()
    where = []

    def work() -> None:
        started.set()
        where.append(threading.current_thread().name)
        assert body_done.wait(10)   # it runs while the body does, in a thread of its own

    def body() -> None:
        assert started.wait(10)
        body_done.set()

    tasks._beside(body, work)
    assert where == [tasks.MEANWHILE]

    def broken() -> None:
        raise ValueError("no module named matplotlib")

    with pytest.raises(ValueError, match="matplotlib"):
        tasks._beside(lambda: None, broken)
    ran = []
    tasks._beside(lambda: ran.append(threading.current_thread().name), None)   # nothing to do: no thread
    assert ran == [threading.current_thread().name]


def test_a_study_imports_matplotlib_only_for_its_figures():
    """The commands that run studies import it while the cluster starts (engine.run_study), not
    when they are imported: a worker forked by the cluster imports its parent's main module again."""
    code = ("import sys; import teleop.apps.cli, teleop.studies.sweep, teleop.studies.engine; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'matplotlib'))")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert done.stdout.strip() == "[]"


def test_a_run_computes_the_reports_and_stops_only_for_metrics_of_theirs(monkeypatch):
    from teleop.config import scenario, system
    from teleop.results.metrics import stopping
    from teleop.runners import inprocess as runner

    rs = system.spec(scenario.load(Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"),
                     case="s2", scheme="B", duration_s=1.0)
    full = runner.simulate(rs)
    tasks.warm_up(rs)   # its run is not one of the rows'
    asked = []
    simulate = runner.simulate
    monkeypatch.setattr(runner, "simulate", lambda *a, **k: asked.append(k["reports"]) or simulate(*a, **k))
    wanted = ("rms_e_w", "supervision.follower.safe_stops", "link.d1.realised.counts.sent", "stop_time_s")
    row = tasks.run_task(0, "x", {}, rs, wanted)
    assert row["error"] is None and asked == [True]
    assert row["supervision.follower.safe_stops"] == full.metrics["supervision"]["follower"]["safe_stops"]
    assert row["link.d1.realised.counts.sent"] == full.metrics["link"]["d1"]["realised"]["counts"]["sent"]
    assert row["stop_time_s"] == stopping(full.trajectory, rs.period_ns * 1e-9)["stop_time_s"]
    lean = tasks.run_task(0, "x", {}, rs, ("rms_e_w", "path_length_m"))
    assert asked == [True, False] and lean["error"] is None
    assert (lean["rms_e_w"], lean["path_length_m"]) == (full.metrics["rms_e_w"], full.metrics["path_length_m"])


def test_a_local_cluster_has_a_worker_per_usable_cpu(monkeypatch):
    from teleop import host

    for cpus, workers in ((8.0, 8), (2.0, 2), (1.5, 1), (0.5, 1)):
        monkeypatch.setattr(host, "usable_cpus", lambda c=cpus: c)
        assert tasks.default_workers() == workers
