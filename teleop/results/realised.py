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

import csv
from array import array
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


def read_proxy_log(stage: Path) -> dict[str, dict[str, np.ndarray]] | None:
    """The proxy's message logs of a run (restarts included), per direction: seq, send_t_ns, fate
    (netem.impair's codes), copy, corrupt; None without a proxy. Its CSV parts as the proxy wrote
    them, else the Parquet table `teleop launch` made of them (netem/messagelog.py). Read into
    typed arrays (LOG_TYPES: 19 bytes a line; an hour's log is millions of lines)."""
    dirs = sorted(d for d in stage.glob("netem*") if d.is_dir())
    if not any(messagelog.csv_parts(d) or (d / messagelog.PARQUET).exists() for d in dirs):
        return None
    fates = {name: code for code, name in enumerate(messagelog.FATES)}
    got: dict[str, list] = {"d1": [], "d2": []}   # per direction, per part: its fields
    for d in dirs:
        parts = messagelog.csv_parts(d)
        for _, path in parts:
            fields = {direction: [array(code) for code in LOG_TYPES] for direction in got}
            with open(path, newline="") as fh:
                lines = csv.reader(fh)
                at = {name: k for k, name in enumerate(next(lines, ()))}
                cols = [at[name] for name in ("direction", *LOG_FIELDS)]
                for line in lines:
                    direction, seq, send, fate, copy, corrupt = (line[k] for k in cols)
                    seq_a, send_a, fate_a, copy_a, corrupt_a = fields[direction]
                    seq_a.append(int(seq))
                    send_a.append(int(send))
                    fate_a.append(fates[fate])
                    copy_a.append(int(copy))
                    corrupt_a.append(int(corrupt))
            for direction in got:
                got[direction].append([np.frombuffer(f, dtype=np.dtype(f.typecode)) for f in fields[direction]])
        if not parts and (d / messagelog.PARQUET).exists():
            import pyarrow as pa
            import pyarrow.compute as pc
            import pyarrow.parquet as pq

            t = pq.read_table(d / messagelog.PARQUET, columns=["direction", *LOG_FIELDS])
            code = pc.index_in(t["fate"], value_set=pa.array(messagelog.FATES)).to_numpy(zero_copy_only=False)
            for direction in got:
                mine = pc.equal(t["direction"], direction).to_numpy(zero_copy_only=False)
                got[direction].append([np.asarray(t[name].to_numpy(zero_copy_only=False)[mine], dtype=np.dtype(typ))
                                       if name != "fate" else code[mine].astype(np.int8)
                                       for name, typ in zip(LOG_FIELDS, LOG_TYPES)])
    out = {}
    for direction, parts in got.items():
        out[direction] = {name: (np.concatenate([p[k] for p in parts]) if parts else np.empty(0, np.dtype(typ)))
                          for k, (name, typ) in enumerate(zip(LOG_FIELDS, LOG_TYPES))}
    return out


def networked(rs, link, direction: str, log: dict[str, np.ndarray], arrivals: np.ndarray, receiver_meta: dict,
              clock: str) -> dict:
    """The report of a networked run from the proxy's log of the direction and the receiver's
    arrivals.i64 rows [seq, send wall, receive wall, imposed delay] and meta.json. The delays are
    those of the messages due within the run (a site stops at its last tick: what it drained
    beyond depends on timing); the counts are the proxy's (every message), but `reordered`, which
    only the receiver knows."""
    model = link.loss(direction)
    first = log["copy"] == 0
    seq, fate = log["seq"][first], log["fate"][first]
    idx = np.argsort(seq, kind="stable")
    seq, fate = seq[idx], fate[idx]
    keep = outside_dropouts(model, seq * rs.period_ns * 1e-9)
    due = arrivals[:, 0] * rs.period_ns + arrivals[:, 3] <= (rs.n_ticks - 1) * rs.period_ns
    arrivals = arrivals[due]
    imposed_s = arrivals[:, 3] * 1e-9
    if clock == "lockstep":
        achieved_s = virtual_achieved_s(arrivals[:, 0], arrivals[:, 0] * rs.period_ns + arrivals[:, 3], rs.period_ns)
    else:
        achieved_s = (arrivals[:, 2] - arrivals[:, 1]) * 1e-9
    forwarded = log["fate"] == 0
    counts = {"sent": int(seq.size), "lost": int(np.sum(fate == 1)), "queue_drops": int(np.sum(log["fate"] == 2)),
              "corrupted": int(np.sum(forwarded & (log["corrupt"] == 1))),
              "duplicated": int(np.sum(forwarded & (log["copy"] == 1) & (log["corrupt"] == 0))),
              "reordered": int(receiver_meta.get("reordered", 0))}
    return (report(imposed_s, achieved_s, (fate == 1)[keep], model, counts),
            (arrivals[:, 0] * rs.period_ns * 1e-9, imposed_s, achieved_s))
