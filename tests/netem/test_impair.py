"""The impairments' decisions against their models, over >= 20 000 messages, from the decision
functions themselves (netem.impair.schedule_all, netem.loss.loss_mask): no real time involved."""

import math

import numpy as np
import pytest

from netem import impair
from netem.impair import parse_impairments
from netem.loss import STREAMS, loss_mask, parse_link, parse_loss
from netem.profiles import ProfileError, constant
from teleop.results import realised

N = 40_000
PERIOD = 1_000_000


def _ci(p: float, n: int, z: float = 4.0) -> float:
    """Half-width of a z-sigma binomial confidence interval."""
    return z * math.sqrt(p * (1 - p) / n)


def _run(spec: str, delay_s: float = 0.1, sizes: int = 100, seed: int = 3):
    code, params, kt, kd = constant(delay_s).compiled()
    ip = parse_impairments(spec).compiled()
    return impair.schedule_all(np.full(N, sizes, np.int64), np.zeros(N, np.bool_), PERIOD, seed, STREAMS["d1"],
                               code, params, kt, kd, ip)


def test_bernoulli_and_gilbert_elliott_loss_match_their_expectation():
    for spec in ("bernoulli:p=0.05", "ge:p=0.01,r=0.25"):
        model = parse_loss(spec)
        code, params, windows = model.compiled()
        lost = loss_mask(code, params, 11, STREAMS["d2"], windows, N, PERIOD)
        rate, burst = realised.expected_loss(model)
        assert abs(lost.mean() - rate) < _ci(rate, N) * (3 if spec.startswith("ge") else 1), spec
        # Burst lengths are geometric: mean 1/(1 − p) (Bernoulli), 1/r (Gilbert); CI of a mean of
        # ~k geometric samples with variance (1 − q)/q².
        k = int(lost.sum() / burst)
        q = 1 / burst
        assert abs(realised.mean_burst(lost) - burst) < 4 * math.sqrt((1 - q) / q**2 / k), spec


@pytest.mark.parametrize("kind", ["normal", "uniform", "pareto", "paretonormal"])
def test_jitter_quantiles_match_the_distribution(kind):
    sigma, d = 0.01, 0.2
    out = _run(f"jitter={kind}:sigma={sigma};reorder=true", delay_s=d)   # no FIFO: each its own delay
    j = (out[:, 0] - np.arange(N) * PERIOD) * 1e-9 - d
    qs = np.array([0.05, 0.25, 0.5, 0.75, 0.95])
    if kind == "normal":
        expect = sigma * np.array([impair.ndtri(q) for q in qs])
    elif kind == "uniform":
        expect = sigma * (2 * qs - 1)
    elif kind == "pareto":
        expect = sigma * ((1 - qs) ** (-1 / 3) - 1)
    else:
        expect = sigma * (0.25 * np.array([impair.ndtri(q) for q in qs]) + 0.75 * ((1 - qs) ** (-1 / 3) - 1))
    # The quantile of the empirical distribution lies within the quantiles of q ± a binomial CI.
    for q, e in zip(qs, expect):
        lo, hi = np.quantile(j, [q - _ci(q, N), q + _ci(q, N)])
        assert lo - 1e-9 <= e <= hi + 1e-9, (kind, q, e, lo, hi)


def test_correlated_jitter_is_correlated_and_fifo_keeps_order():
    out = _run("jitter=normal:sigma=0.02,corr=0.75")
    rel = out[:, 0]
    assert np.all(np.diff(rel) >= 0)       # FIFO by default: never overtakes
    j = _run("jitter=normal:sigma=0.02,corr=0.75;reorder=true")[:, 0] - np.arange(N) * PERIOD
    r1 = np.corrcoef(j[:-1], j[1:])[0, 1]
    assert r1 > 0.5, r1
    assert np.any(np.diff(_run("jitter=normal:sigma=0.02;reorder=true")[:, 0]) < 0)  # reorder overtakes


def test_duplicate_and_corrupt_counts_within_binomial_intervals():
    out = _run("duplicate=0.02;corrupt=0.01")
    dup = out[:, 2] >= 0
    assert abs(dup.mean() - 0.02) < _ci(0.02, N)
    assert abs(out[:, 3].mean() - 0.01) < _ci(0.01, N)
    assert np.all(out[dup, 2] == out[dup, 0])    # without a rate link the copy is released with it
    # Independent draws: corrupt and duplicate do not move together.
    both = (dup & (out[:, 3] == 1)).mean()
    assert abs(both - 0.0002) < _ci(0.0002, N)


def test_rate_limit_hand_computed_cases():
    # 100 bytes at 1600 kbit/s: 0.5 ms on the wire, below the 1 ms period: no queueing at all.
    out = _run("rate=1600", delay_s=0.05)
    send = np.arange(N) * PERIOD
    assert np.all(out[:, 1] == impair.DELIVERED)
    assert np.all(out[:, 0] - send == 500_000 + 50_000_000)
    # 400 kbit/s: 2 ms each, twice the offered rate: a queue of 10 fills, half the messages are
    # tail-dropped, and an accepted message waits for the 9 ahead of it and its own 2 ms.
    out = _run("rate=400,queue=10", delay_s=0.05)
    drops = out[:, 1] == impair.QUEUE_DROP
    assert abs(drops[1000:].mean() - 0.5) < 0.01
    sojourn = (out[~drops, 0] - send[~drops])[1000:] - 50_000_000
    assert np.all(np.abs(sojourn - 10 * 2_000_000) <= 2_000_000), (sojourn.min(), sojourn.max())
    # The queue is the only memory: releases of accepted messages are 2 ms apart.
    assert np.all(np.diff(out[~drops, 0][1000:]) == 2_000_000)


def test_slots_release_in_bursts_at_boundaries():
    out = _run("slot=2,10", delay_s=0.01)
    rel = out[:, 0]
    send = np.arange(N) * PERIOD
    assert np.all(rel >= send + 10_000_000)
    boundaries = np.unique(rel)
    gaps = np.diff(boundaries) * 1e-6
    assert gaps.min() >= 2.0 - 1e-6 and gaps.max() <= 10.0 * 2   # a gap is one draw, or two with no release in between
    assert len(boundaries) < N / 2   # bursts: several messages per slot


def test_same_seed_same_decisions_and_the_link_string_syntax():
    a, b = _run("jitter=pareto:sigma=0.005;duplicate=0.1;corrupt=0.1;reorder=true"), \
        _run("jitter=pareto:sigma=0.005;duplicate=0.1;corrupt=0.1;reorder=true")
    assert np.array_equal(a, b)
    assert not np.array_equal(a, _run("jitter=pareto:sigma=0.005;duplicate=0.1;corrupt=0.1;reorder=true", seed=4))
    delay, loss, imp = parse_link("constant:0.05;jitter=normal:sigma=0.01;duplicate=0.01;loss=bernoulli:p=0.1",
                                  "d1", 10)
    assert delay.at(0) == 0.05 and loss.spec == "bernoulli:p=0.1" and imp.duplicate == 0.01
    assert parse_impairments(imp.describe()) == imp
    for bad, why in [("jitter=normal", "needs sigma"), ("duplicate=2", "outside"), ("slot=5", "MIN_MS,MAX_MS"),
                     ("rate=100,queue=0", "outside"), ("reorder=yes", "true or false"), ("wobble=1", "cannot read")]:
        with pytest.raises(ProfileError, match=why):
            parse_link(f"constant:0.1;{bad}", "d1", 10)
