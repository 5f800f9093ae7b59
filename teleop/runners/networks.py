"""A run's network: what the link does to its messages, both directions, decided up front as the
proxy decides it (loss, delay, jitter, rate, slots, duplicates, corruption: netem/loss.py,
netem/impair.py), since it depends on the seed and the messages alone; and the networks this
process keeps, so that the runs of one network decide it once.
"""

from __future__ import annotations

import collections
import copy
import hashlib
import pickle
import threading
from dataclasses import dataclass

import numpy as np

from netem import impair
from netem.loss import STREAMS, loss_mask
from teleop.config import system
from teleop.net import wire
from teleop.results import realised
from teleop.runners.concurrency import concurrently


@dataclass(frozen=True)
class Imposed:
    """What the link does to one direction's messages 0..n−1, as the proxy decides it (netem/impair.py)."""

    release_ns: np.ndarray   # (n,) int64
    fate: np.ndarray         # (n,) int64: DELIVERED, LOST, QUEUE_DROP
    copy_release_ns: np.ndarray   # (n,) int64, -1: not duplicated
    corrupt: np.ndarray      # (n,) bool
    copy_fate: np.ndarray    # (n,) int64
    lost_by_model: np.ndarray     # (n,) bool: lost by the loss model, dropout windows aside

    @property
    def unusable(self) -> np.ndarray:
        """Never used by the receiver: lost, queue-dropped or corrupted (rejected by its decoder)."""
        return (self.fate != impair.DELIVERED) | self.corrupt

    def counts(self, reordered: int) -> dict[str, int]:
        copies = (self.copy_release_ns >= 0) & (self.copy_fate == impair.DELIVERED) & (self.fate == impair.DELIVERED)
        return {"sent": int(self.fate.size), "lost": int(np.sum(self.fate == impair.LOST)),
                "queue_drops": int(np.sum(self.fate == impair.QUEUE_DROP)
                                   + np.sum((self.copy_release_ns >= 0) & (self.copy_fate == impair.QUEUE_DROP))),
                "corrupted": int(np.sum(self.corrupt & (self.fate == impair.DELIVERED)) + np.sum(copies & self.corrupt)),
                "duplicated": int(np.sum(copies & ~self.corrupt)), "reordered": int(reordered)}


def impose(rs: system.RunSpec, link: system.LinkSetup, direction: str, run_id: str) -> Imposed:
    """The link's decisions for every message of a direction (loss, then netem.impair.schedule);
    run_id sets the messages' wire size, which a rate limit serialises."""
    n = rs.n_ticks
    code, params, windows = link.loss(direction).compiled()
    stream = STREAMS[direction]
    lost = loss_mask(code, params, link.seed, stream, windows, n, rs.period_ns)
    by_model = lost if len(windows) == 0 else loss_mask(code, params, link.seed, stream, np.zeros((0, 2)), n,
                                                         rs.period_ns)
    seq = np.arange(n, dtype=np.int64)
    sender = "follower" if direction == "d1" else "leader"
    sizes = wire.state_sizes(run_id, sender, seq, seq * rs.period_ns)
    dcode, dparams, dkt, dkd = link.delay(direction).compiled()
    out = impair.schedule_all(sizes, lost, rs.period_ns, link.seed, stream, dcode, dparams, dkt, dkd,
                              link.impair(direction).compiled())
    return Imposed(out[:, 0], out[:, 1], out[:, 2], out[:, 3] != 0, out[:, 4], by_model)


# A study's runs that share a network (Test C: the three schemes of each case and seed) find its
# decisions made: this process keeps the networks it decided last, NETWORKS_BYTES of them at most
# (a network of 100 s at 1 kHz is ~15 MB); one larger than that is used and not kept.
NETWORKS_BYTES = 128 * 2**20
_kept: collections.OrderedDict[bytes, "Network"] = collections.OrderedDict()   # oldest first
_kept_lock = threading.Lock()   # a Dask worker may run tasks on several threads


@dataclass(frozen=True)
class Network:
    """What the link does to a run's messages, both directions: the decisions (Imposed), the order
    of their releases, the first release of any message from each on (earliest[m] = min of
    release_ns[m:], which the runner's `_runnable` reads), and the link's reports (realised.simulated) by
    number of reordered messages, added the first time a run asks for one. Shared by the runs of
    one network, which only read its arrays."""

    imposed: dict[str, Imposed]
    order: dict[str, np.ndarray]
    earliest: dict[str, np.ndarray]
    reports: dict[tuple[str, int], tuple[dict, tuple]]

    def report(self, rs: system.RunSpec, link: system.LinkSetup, direction: str, reordered: int) -> tuple[dict, tuple]:
        """realised.simulated of a direction (a copy of the report: it goes into a run's metrics)."""
        key = direction, reordered
        if key not in self.reports:
            self.reports[key] = realised.simulated(rs, link, direction, self.imposed[direction], reordered)
        report, series = self.reports[key]
        return copy.deepcopy(report), series

    @property
    def nbytes(self) -> int:
        """The memory its arrays hold (a view counts as the array it views)."""
        arrays = [a for imp in self.imposed.values() for a in vars(imp).values()]
        arrays += [*self.order.values(), *self.earliest.values()]
        arrays += [a for _, series in self.reports.values() for a in series]
        held = {id(base): base.nbytes for a in arrays for base in [a if a.base is None else a.base]}
        return sum(held.values())


def network_key(rs: system.RunSpec, link: system.LinkSetup, run_id: str) -> bytes:
    """What names a run's network: everything impose and the reports read (the run's length and
    period, the run id, the link). Runs with the same key share one Network (teleop.studies.tasks
    puts them in one task, so that one worker decides it once)."""
    return hashlib.blake2b(pickle.dumps((rs.n_ticks, rs.period_ns, run_id, link.seed, link.d1.compiled(),
                                         link.d2.compiled(), link.loss1.compiled(), link.loss2.compiled(),
                                         link.impair1, link.impair2))).digest()


def _decide(rs: system.RunSpec, link: system.LinkSetup, direction: str, run_id: str) -> tuple:
    """A direction's part of a Network: (Imposed, order of release, earliest release from each on)."""
    imposed = impose(rs, link, direction, run_id)
    order = np.argsort(imposed.release_ns, kind="stable").astype(np.int64)
    earliest = np.minimum.accumulate(imposed.release_ns[::-1])[::-1].copy()
    # What lets the site behind always run its next tick (the runner's `_runnable`): message k is not released
    # before t_{k-1} (it is never before it is sent, t_k; a loss's release may be a rounding earlier).
    if np.any(earliest <= (np.arange(earliest.size) - 1) * rs.period_ns):
        raise RuntimeError(f"{direction}: a message is released a period or more before it is sent")
    return imposed, order, earliest


def network(rs: system.RunSpec, link: system.LinkSetup, run_id: str, threads: int = 1) -> Network:
    """The link's decisions for a run (impose, both directions; with threads >= 2 side by side),
    made once per network and process (network_key)."""
    key = network_key(rs, link, run_id)
    with _kept_lock:
        kept = _kept.pop(key, None)
        if kept is not None:
            _kept[key] = kept   # the newest again
            return kept
    decided = concurrently([lambda d=d: _decide(rs, link, d, run_id) for d in ("d1", "d2")], threads)
    made = Network(*({d: out[k] for d, out in zip(("d1", "d2"), decided)} for k in range(3)), {})
    with _kept_lock:
        _kept[key] = made
        sizes = {k: net.nbytes for k, net in _kept.items()}
        while _kept and sum(sizes.values()) > NETWORKS_BYTES:
            del sizes[next(iter(_kept))]
            _kept.popitem(last=False)
    return made


def forget() -> None:
    """Drop the kept networks."""
    with _kept_lock:
        _kept.clear()
