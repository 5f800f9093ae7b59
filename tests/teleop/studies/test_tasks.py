"""How a study's runs are cut into Dask tasks: short runs share one, long ones go alone."""

from types import SimpleNamespace

import pytest

from teleop.studies import tasks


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


def _environ(name: str) -> str | None:
    import os

    return os.environ.get(name)


def test_a_local_worker_keeps_glibc_s_malloc_thresholds():
    """Dask's nanny sets MALLOC_TRIM_THRESHOLD_, which fixes glibc's mmap threshold too: every run
    would map and fault in its arrays anew (tasks.LOCAL_WORKER_ENV)."""
    with tasks.connect(None, 1) as client:
        assert set(client.run(_environ, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
