"""A Dask scheduler and workers as separate processes of a test, on free loopback ports."""

import contextlib
import os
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


def _resident() -> int:
    """This process's resident memory [MB]."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") // 2**20


def resident_after_freeing(mb: int) -> int:
    """How much more this process holds [MB] after making and dropping an array of `mb` (run in a
    worker: whether it keeps what its runs free, teleop.studies.heap)."""
    import numpy as np

    before = _resident()
    a = np.ones(mb * 2**20 // 8)   # written, so resident (np.zeros would be calloc's untouched pages)
    del a
    return _resident() - before


def given_back_by_trim() -> int:
    """How much less this process holds [MB] once glibc's malloc_trim(0) has given its free memory
    back (docs/studies.md: a worker of a cluster that runs on, between studies)."""
    import ctypes

    before = _resident()
    ctypes.CDLL(None).malloc_trim(0)
    return before - _resident()
