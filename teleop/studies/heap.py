"""The heap of a Dask worker: it keeps the memory its runs free, for the next run to reuse.

A run's records and workspace are tens of MB (a 100 s run of Test B: its follower's record 35 MB,
its leader's 27 MB). With glibc's defaults each is given back to the system when the run ends (an
allocation over the mmap threshold is unmapped when freed, a free top of the heap over the trim
threshold is trimmed), so every run faulted its pages in again and the kernel zeroed them: 1 858
minor faults per 100 s run of Test B in a lone process, ~420 in a worker's task thread, whose
arena is made of heaps of at most 64 MB each and gives up a whole heap once it is free.

WORKER_HEAP, glibc's malloc parameters by the names of their environment variables:
- MALLOC_ARENA_MAX 1: every thread allocates from the one main heap (a thread takes its arena
  when it first allocates, so this comes before any thread but the first has allocated);
- MALLOC_MMAP_THRESHOLD_ 256 MB: arrays up to that size come from the heap (glibc before 2.35
  refuses more than 32 MiB: `hold` then sets 32 MiB, and a larger array is mapped as before);
- MALLOC_TRIM_THRESHOLD_ 512 MB: the free top of the heap is given back only past that.
A worker then holds the highest its heap has reached, until the worker process exits (free memory
below a live allocation is never given back; `malloc_trim(0)` gives it back: docs/studies.md).

Who sets it: a local cluster's forkserver calls `hold` first of all (teleop.studies.forkwarm), and
every worker it forks inherits it; the Compose profile's workers have it in their
environment (docker-compose.yml), which glibc reads as the worker's interpreter starts. This module
imports nothing but ctypes, so that a forkserver sets the heap before it imports anything else.
"""

import ctypes

WORKER_HEAP = {"MALLOC_ARENA_MAX": 1, "MALLOC_MMAP_THRESHOLD_": 256 * 2**20, "MALLOC_TRIM_THRESHOLD_": 512 * 2**20}
OLD_GLIBC_MMAP_MAX = 32 * 2**20   # the largest mmap threshold glibc takes before 2.35
_MALLOPT = {"MALLOC_ARENA_MAX": -8, "MALLOC_MMAP_THRESHOLD_": -3, "MALLOC_TRIM_THRESHOLD_": -1}   # malloc.h


def hold() -> dict[str, int] | None:
    """Set WORKER_HEAP in this process's glibc with mallopt(3); the values set, by name (None where
    there is no glibc)."""
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return None
    done = {}
    for name, value in WORKER_HEAP.items():
        took = mallopt(_MALLOPT[name], value) == 1
        if not took and name == "MALLOC_MMAP_THRESHOLD_":
            value = OLD_GLIBC_MMAP_MAX
            took = mallopt(_MALLOPT[name], value) == 1
        if took:
            done[name] = value
    return done
