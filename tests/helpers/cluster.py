"""A Dask scheduler and workers as separate processes of a test, on free loopback ports."""

import contextlib
import subprocess
import sys
from pathlib import Path

from teleop.apps.launch import free_port
from waits import wait_listening


@contextlib.contextmanager
def dask_cluster(workers: int):
    """tcp://127.0.0.1:PORT of a `dask scheduler` with `workers` single-threaded `dask worker`
    processes; all are terminated (killed if they hang) on exit."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    dask = str(Path(sys.executable).parent / "dask")
    quiet = {"stdout": subprocess.DEVNULL, "stderr": subprocess.DEVNULL}
    procs = [subprocess.Popen([dask, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              **quiet)]
    try:
        wait_listening(port)
        for _ in range(workers):
            procs.append(subprocess.Popen([dask, "worker", address, "--host", "127.0.0.1", "--nthreads", "1",
                                           "--no-dashboard", "--no-nanny"], **quiet))
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
