"""Facts of the host this process runs on, read from Linux (each has a fallback elsewhere): the CPUs
it may use, whether other work keeps them busy, the CPU time a hypervisor took.

The in-process runner reads them to choose its threads, a study to size its local cluster, the
bench and the real-time tests to say what the host gave them.
"""

from __future__ import annotations

import os
from pathlib import Path


def usable_cpus() -> float:
    """The CPUs this process may run on: its affinity, less a cgroup's quota (a container's --cpus)."""
    cpus = float(len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1)
    try:
        quota, period = Path("/sys/fs/cgroup/cpu.max").read_text().split()[:2]
        if quota != "max":
            cpus = min(cpus, int(quota) / int(period))
    except (OSError, ValueError):
        pass
    return cpus


BUSY_PRESSURE = 10.0   # % of the last 10 s in which runnable tasks waited for a CPU


def cpus_busy(pressure: Path = Path("/proc/pressure/cpu")) -> bool:
    """Whether other work keeps this machine's CPUs busy now: runnable tasks waited for a CPU more
    than BUSY_PRESSURE % of the last 10 s (Linux's pressure stall information, /proc/pressure/cpu),
    or, where it is not to be read, the load average of the last minute is above the CPUs less one."""
    try:
        some = pressure.read_text().split("\n", 1)[0].split()
        return float(dict(field.split("=") for field in some[1:])["avg10"]) > BUSY_PRESSURE
    except (OSError, ValueError, KeyError, IndexError):
        pass
    try:
        return os.getloadavg()[0] > usable_cpus() - 1
    except OSError:
        return False


def cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs since boot (/proc/stat), None where there is none (the
    bench's and the real-time tests' measure of the CPU a hypervisor took)."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:9]
    except OSError:
        return None
    values = [int(v) for v in fields]
    return values[7], sum(values)


def available_memory() -> int:
    """Bytes of memory available to a new allocation: /proc/meminfo's MemAvailable (Linux), else
    the free physical pages."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError):
        pass
    return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
