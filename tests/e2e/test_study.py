"""The Compose profile `study` end to end: a scheduler and two workers in containers of the one
image, a study submitted from the host with --cluster, every row that of the in-process runner."""

import os
import subprocess
import sys
import time
from pathlib import Path

import cloudpickle
import cluster
import pytest
from cluster import resident_after_freeing

from teleop.apps.launch import free_port
from teleop.config import scenario, system
from teleop.runners import inprocess as runner
from teleop.studies import heap, table

pytestmark = pytest.mark.e2e

ROOT = Path(__file__).resolve().parents[2]
STUDY = f"""[study]
scenario = "{ROOT / 'scenarios' / 'test_b.toml'}"
duration_s = 2
metrics = ["rms_e_w", "rms_qdot_m"]

[axes]
scheme = ["A", "B"]
seed = [1, 2, 3]
"""


def _wait_scheduler(port: int, workers: int, timeout_s: float = 120.0) -> None:
    """Until the scheduler behind the published port answers and `workers` have joined it (Docker's
    proxy accepts connections on the port before the scheduler in the container is up)."""
    from dask.distributed import Client

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            with Client(f"tcp://127.0.0.1:{port}", timeout="5s") as client:
                client.wait_for_workers(workers, timeout=timeout_s)
            return
        except OSError:
            assert time.monotonic() < deadline, f"no scheduler behind port {port} after {timeout_s:g} s"
            time.sleep(0.5)


def test_study_profile_runs_a_study_submitted_from_the_host(deploy, tmp_path, timings):
    port = free_port()
    d = deploy(study_port=port)
    try:
        t0 = time.monotonic()
        d.compose("--profile", "study", "up", "-d", "--scale", "worker=2", "scheduler", "worker")
        _wait_scheduler(port, 2)
        timings("compose --profile study up -d to the scheduler and 2 workers ready", time.monotonic() - t0)
        from dask.distributed import Client

        with Client(f"tcp://127.0.0.1:{port}", timeout="10s") as client:   # the heap a worker keeps
            def environ() -> dict:
                return {name: os.environ.get(name) for name in heap.WORKER_HEAP}

            assert list(client.run(environ).values()) == [{k: str(v) for k, v in heap.WORKER_HEAP.items()}] * 2
            # The workers have no tests/helpers: the function goes by value (Dask sends a lambda
            # through cloudpickle, which then sends a function it calls from a module so registered).
            cloudpickle.register_pickle_by_value(cluster)
            try:
                for worker in client.scheduler_info()["workers"]:
                    held = client.submit(lambda mb: resident_after_freeing(mb), 48, workers=[worker], pure=False)
                    assert held.result() >= 40, worker
            finally:
                cloudpickle.unregister_pickle_by_value(cluster)
        path = tmp_path / "study.toml"
        path.write_text(STUDY)
        out = tmp_path / "out"
        t0 = time.monotonic()
        proc = subprocess.run([str(Path(sys.executable).parent / "teleop"), "study", str(path), "--out", str(out),
                               "--cluster", f"tcp://127.0.0.1:{port}", "--workers", "2"],
                              capture_output=True, text=True, timeout=600)
        timings("teleop study --cluster (6 runs of 2 s)", time.monotonic() - t0)
        assert proc.returncode == 0, f"{proc.stderr[-3000:]}\n{d.logs()}"
        assert "Traceback" not in proc.stderr and "Mismatched versions" not in proc.stderr, proc.stderr[-3000:]
        rows = table.read(out / table.RESULTS)
        assert len(rows) == 6 and all(r["error"] is None for r in rows)
        workers = {r["worker"].split(":")[0] for r in rows}
        containers = {c["id"][:12] for c in d.containers() if c["service"] == "worker"}
        assert len(containers) == 2 and workers <= containers, (workers, containers)   # hostname = container id
        sc = scenario.load(ROOT / "scenarios" / "test_b.toml")
        for r in rows:
            m = runner.simulate(system.spec(sc, None, r["scheme"], r["seed"], 2.0)).metrics
            assert (r["rms_e_w"], r["rms_qdot_m"]) == (m["rms_e_w"], m["rms_qdot_m"]), r
    finally:
        d.compose("--profile", "study", "down", "-v", "--remove-orphans", "--timeout", "10", check=False)
