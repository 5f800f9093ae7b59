"""Imposed against realised, per direction: what the link was asked to do and what it did.

    imposed_delay_ms   quantiles of the delay the link imposed on the messages the receiver got
    achieved_delay_ms  quantiles of the delay achieved at the receiver: in real time its receive
                       wall clock minus the sender's; in virtual time (simulate, lockstep) the
                       first exchange tick at or after the release minus the send time
    ks_distance        Kolmogorov–Smirnov distance between those two samples (0: the same)
    loss               rate and mean burst length of the loss model's losses (dropout windows
                       aside) against the model's expectation (None where it has no closed form)
    counts             sent, lost, queue_drops, corrupted (forwarded with a flipped bit: the
                       receiver's checksum rejects them, its meta.json counts them by reason),
                       duplicated (uncorrupted copies forwarded: the receiver ignores them),
                       reordered (delivered older than the sample held: not used)

The self-check netem lacks (measured studies report netem's realised jitter below the one asked).
"""

from pathlib import Path

import numpy as np

from netem import loss as lossmod
from netem import messagelog
from teleop.kernels.jit import NO_RUNTIME, kernel

QUANTILES = (0.05, 0.5, 0.95, 0.99)


def quantiles_ms(x_s: np.ndarray, sorted_s: np.ndarray | None = None) -> dict:
    """QUANTILES, mean and max of x_s [s], in ms. sorted_s: x_s sorted, if at hand (its quantiles
    are the same numbers, found faster); the mean is summed in x_s's own order."""
    x = np.asarray(x_s, dtype=np.float64) * 1e3
    if x.size == 0:
        return {"n": 0, **{f"p{round(q * 100)}": None for q in QUANTILES}, "mean": None, "max": None}
    ranked = x if sorted_s is None else sorted_s * 1e3   # scaling keeps the order and the values
    values = np.quantile(ranked, QUANTILES)   # one partition for all of them
    return {"n": int(x.size), **{f"p{round(q * 100)}": float(v) for q, v in zip(QUANTILES, values)},
            "mean": float(np.mean(x)), "max": float(np.max(x))}


@kernel(**NO_RUNTIME)
def _ks_sorted(a, b):
    """sup |F_a − F_b| of two sorted, non-empty samples: one merge of both, the two empirical
    distributions compared at each distinct value of either (where the supremum is attained),
    up to the first NaN."""
    na, nb = a.size, b.size
    i = j = 0
    worst = 0.0
    while i < na or j < nb:
        x = a[i] if j >= nb or (i < na and a[i] <= b[j]) else b[j]   # the next value of either
        if x != x:   # NaN, sorted last: no value is at or below it (and the merge would not move)
            break
        while i < na and a[i] <= x:
            i += 1
        while j < nb and b[j] <= x:
            j += 1
        worst = max(worst, abs(i / na - j / nb))   # F_a(x), F_b(x): the counts at or below x
    return worst


def ks_distance(a: np.ndarray, b: np.ndarray) -> float | None:
    """sup |F_a − F_b| of the empirical distributions of two sorted samples (attained at a sample
    point of either)."""
    if a.size == 0 or b.size == 0:
        return None
    return float(_ks_sorted(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64)))


def mean_burst(lost: np.ndarray) -> float | None:
    """Mean length of the runs of consecutive losses (None without losses)."""
    lost = np.asarray(lost, dtype=bool)
    if not lost.any():
        return None
    edges = np.diff(np.concatenate([[0], lost.astype(np.int8), [0]]))
    return float(np.sum(lost) / np.sum(edges == 1))


def expected_loss(model: lossmod.LossModel) -> tuple[float, float | None]:
    """(loss rate, mean burst length) of the model in steady state (dropouts aside). Bernoulli: p and
    1/(1 − p); Gilbert–Elliott: π_bad = p/(p + r), rate π_good·good + π_bad·bad, and for the
    simple Gilbert model (good = 0, bad = 1) bursts of mean 1/r; otherwise no closed form (None)."""
    if model.code == lossmod.BERNOULLI:
        p = model.params[0]
        return p, (1.0 / (1.0 - p) if p < 1.0 else None)
    if model.code == lossmod.GILBERT_ELLIOTT:
        p, r, good, bad = model.params
        if p + r == 0:
            return good, None
        pi_bad = p / (p + r)
        return (1 - pi_bad) * good + pi_bad * bad, (1.0 / r if good == 0.0 and bad == 1.0 and r > 0 else None)
    return 0.0, None


def outside_dropouts(model: lossmod.LossModel, send_s: np.ndarray) -> np.ndarray:
    """Messages sent outside every dropout window (those the loss model alone decides)."""
    keep = np.ones(send_s.shape, dtype=bool)
    for start, duration in model.dropouts:
        keep &= ~((send_s >= start) & (send_s < start + duration))
    return keep


def report(imposed_s, achieved_s, lost_by_model, model: lossmod.LossModel, counts: dict) -> dict:
    """lost_by_model: in seq order, the loss model's decisions on the messages sent outside dropouts."""
    rate, burst = expected_loss(model)
    lost = np.asarray(lost_by_model, dtype=bool)
    ranked = [np.sort(np.asarray(x, dtype=np.float64)) for x in (imposed_s, achieved_s)]   # sorted once for both
    return {"imposed_delay_ms": quantiles_ms(imposed_s, ranked[0]),
            "achieved_delay_ms": quantiles_ms(achieved_s, ranked[1]),
            "ks_distance": ks_distance(*ranked),
            "loss": {"rate": float(np.mean(lost)) if lost.size else None, "expected_rate": rate,
                     "mean_burst": mean_burst(lost), "expected_mean_burst": burst},
            "counts": counts}


def virtual_achieved_s(seq: np.ndarray, release_ns: np.ndarray, period_ns: int) -> np.ndarray:
    """Virtual time: a message released at r is used at the first tick at or after r."""
    send = seq * period_ns
    used = -(-release_ns // period_ns) * period_ns
    return (used - send) * 1e-9


def simulated(rs, link, direction: str, imposed, reordered: int) -> tuple[dict, tuple]:
    """(report, series (send time, imposed, achieved) [s] for the figure)""" + """ The report of an in-process run (teleop.runners.networks.Imposed of the direction)."""
    seq = np.arange(imposed.release_ns.size, dtype=np.int64)
    ok = ~imposed.unusable & (imposed.release_ns <= (rs.n_ticks - 1) * rs.period_ns)   # due within the run
    rel = imposed.release_ns[ok]
    model = link.loss(direction)
    keep = outside_dropouts(model, seq * rs.period_ns * 1e-9)
    imposed_s, achieved_s = (rel - seq[ok] * rs.period_ns) * 1e-9, virtual_achieved_s(seq[ok], rel, rs.period_ns)
    return (report(imposed_s, achieved_s, imposed.lost_by_model[keep], model, imposed.counts(reordered)),
            (seq[ok] * rs.period_ns * 1e-9, imposed_s, achieved_s))


LOG_FIELDS = ("seq", "send_t_ns", "fate", "copy", "corrupt")
LOG_TYPES = ("q", "q", "b", "b", "b")   # int64, int64, then three int8: codes and flags
LOG_CHUNK = 1 << 18   # log lines read at a time


class LogTally:
    """One direction's proxy log, taken chunk by chunk: the counts, and the fate of each
    message's first copy by sequence number (1 byte a message: -1 where none was logged)."""

    def __init__(self) -> None:
        self.fate_by_seq = np.full(0, -1, np.int8)
        self.queue_drops = self.corrupted = self.duplicated = 0

    def add(self, seq: np.ndarray, fate: np.ndarray, copy: np.ndarray, corrupt: np.ndarray) -> None:
        first = copy == 0
        top = int(seq.max(initial=-1)) + 1
        if top > self.fate_by_seq.size:
            grown = np.full(max(top, 2 * self.fate_by_seq.size), -1, np.int8)
            grown[:self.fate_by_seq.size] = self.fate_by_seq
            self.fate_by_seq = grown
        self.fate_by_seq[seq[first]] = fate[first]
        forwarded = fate == 0
        self.queue_drops += int(np.sum(fate == 2))
        self.corrupted += int(np.sum(forwarded & (corrupt == 1)))
        self.duplicated += int(np.sum(forwarded & (copy == 1) & (corrupt == 0)))

    def seq_fate(self) -> tuple[np.ndarray, np.ndarray]:
        """(seq, fate) of every message logged, by seq."""
        seq = np.flatnonzero(self.fate_by_seq >= 0)
        return seq, self.fate_by_seq[seq]


def _log_chunks(stage: Path):
    """(direction, seq, fate, copy, corrupt) arrays of the proxy's logs (restarts included), at
    most LOG_CHUNK lines at a time: its CSV parts as the proxy wrote them, else the Parquet table
    `teleop launch` made of them (netem/messagelog.py)."""
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    fates = pa.array(messagelog.FATES)
    columns = ["direction", *LOG_FIELDS]
    for d in sorted(d for d in stage.glob("netem*") if d.is_dir()):
        parts = messagelog.csv_parts(d)
        if parts:
            batches = (b for _, path in parts for b in messagelog.csv_batches(path, columns))
        elif (d / messagelog.PARQUET).exists():
            batches = pq.ParquetFile(d / messagelog.PARQUET).iter_batches(batch_size=LOG_CHUNK, columns=columns)
        else:
            continue
        for b in batches:
            direction = b.column("direction")
            code = pc.index_in(b.column("fate"), value_set=fates).to_numpy(zero_copy_only=False).astype(np.int8)
            cols = [b.column(name).to_numpy(zero_copy_only=False) for name in ("seq", "copy", "corrupt")]
            for name in ("d1", "d2"):
                mine = pc.equal(direction, name).to_numpy(zero_copy_only=False)
                seq, copy, corrupt = (np.asarray(c[mine], dtype=np.int64) for c in cols)
                yield name, seq, code[mine], copy.astype(np.int8), corrupt.astype(np.int8)


def read_proxy_log(stage: Path) -> dict[str, LogTally] | None:
    """The proxy's message logs of a run, per direction, tallied (LogTally); None without a proxy."""
    dirs = sorted(d for d in stage.glob("netem*") if d.is_dir())
    if not any(messagelog.csv_parts(d) or (d / messagelog.PARQUET).exists() for d in dirs):
        return None
    out = {"d1": LogTally(), "d2": LogTally()}
    for direction, seq, fate, copy, corrupt in _log_chunks(stage):
        out[direction].add(seq, fate, copy, corrupt)
    return out


SAMPLE_CAP = 1 << 20   # messages whose delays a direction's statistics keep at most (~17 min at 1 kHz)


class Sample:
    """Columns of a per-message (or per-tick) record taken chunk by chunk, in bounded memory:
    every row while the record has at most SAMPLE_CAP rows, else every k-th row of the record
    (k = `every`, from its length); each column's count and max exact. The quantiles, the mean
    and the KS distance of a longer record are its sample's, and say so (`sampled_every`)."""

    def __init__(self, rows: int) -> None:
        self.every = max(1, -(-rows // SAMPLE_CAP))
        self.parts: dict[str, list] = {}
        self.maxima: dict[str, list] = {}
        self.n: dict[str, int] = {}

    def take(self, index: np.ndarray, **columns: np.ndarray) -> None:
        """Rows of the record at positions index (ascending), one array per column."""
        pick = slice(None) if self.every == 1 else index % self.every == 0
        for name, c in columns.items():
            self.parts.setdefault(name, []).append(c[pick])
            if c.size:
                self.maxima.setdefault(name, []).append(np.max(c))
            self.n[name] = self.n.get(name, 0) + c.size

    def values(self, name: str) -> np.ndarray:
        return np.concatenate(self.parts.get(name) or [np.empty(0)])

    def exact(self, stats: dict, name: str, scale: float = 1.0) -> dict:
        """stats (quantiles_ms's or the like, of values(name) × scale) with the exact count and
        max of the column when sampled, and `sampled_every`."""
        if self.every > 1 and self.n.get(name):
            if "n" in stats:
                stats["n"] = self.n[name]
            if "max" in stats:
                stats["max"] = float(np.max(np.array(self.maxima[name]))) * scale
            stats["sampled_every"] = self.every
        return stats


def take_arrivals(sample: Sample, first: int, rows: np.ndarray, rs, clock: str) -> None:
    """A chunk of a receiver's arrivals (rows first.. of arrivals.i64: seq, send wall, receive
    wall, imposed delay) into sample: `error_ms` (achieved − imposed wall-clock delay) of every
    row; `send_s`, `imposed_s` and `achieved_s` of the messages due within the run (a site stops
    at its last tick: what it drained beyond depends on timing). In virtual time the achieved
    delay is the first exchange tick at or after the release minus the send time."""
    index = first + np.arange(len(rows), dtype=np.int64)
    sample.take(index, error_ms=((rows[:, 2] - rows[:, 1]) * 1e-6 - rows[:, 3] * 1e-6))
    due = rows[:, 0] * rs.period_ns + rows[:, 3] <= (rs.n_ticks - 1) * rs.period_ns
    rows = rows[due]
    if clock == "lockstep":
        achieved_s = virtual_achieved_s(rows[:, 0], rows[:, 0] * rs.period_ns + rows[:, 3], rs.period_ns)
    else:
        achieved_s = (rows[:, 2] - rows[:, 1]) * 1e-9
    sample.take(index[due], send_s=rows[:, 0] * rs.period_ns * 1e-9, imposed_s=rows[:, 3] * 1e-9,
                achieved_s=achieved_s)


def networked(rs, link, direction: str, log: LogTally, sample: Sample, receiver_meta: dict) -> tuple[dict, tuple]:
    """The report of a networked run from the proxy's log of the direction (tallied) and the
    receiver's arrivals (take_arrivals) and meta.json; and the figure's series (send time,
    imposed, achieved) [s]. The counts are the proxy's (every message), but `reordered`, which
    only the receiver knows."""
    model = link.loss(direction)
    seq, fate = log.seq_fate()
    keep = outside_dropouts(model, seq * rs.period_ns * 1e-9)
    imposed_s, achieved_s = sample.values("imposed_s"), sample.values("achieved_s")
    counts = {"sent": int(seq.size), "lost": int(np.sum(fate == 1)), "queue_drops": log.queue_drops,
              "corrupted": log.corrupted, "duplicated": log.duplicated,
              "reordered": int(receiver_meta.get("reordered", 0))}
    out = report(imposed_s, achieved_s, (fate == 1)[keep], model, counts)
    sample.exact(out["imposed_delay_ms"], "imposed_s", 1e3)
    sample.exact(out["achieved_delay_ms"], "achieved_s", 1e3)
    return out, (sample.values("send_s"), imposed_s, achieved_s)
