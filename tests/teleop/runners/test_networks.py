"""The networks a process keeps: the runs of one network share its decisions, each bit for bit what
it is alone; the kept ones are bounded in memory."""

from pathlib import Path

import numpy as np

from teleop.config import scenario, system
from teleop.runners import inprocess as runner
from teleop.runners import networks

SCENARIOS = Path(__file__).resolve().parents[3] / "scenarios"


def _run(sc, **kw):
    return runner.simulate(system.spec(sc, **kw))


def test_runs_of_one_network_share_its_decisions_and_match_a_fresh_run(test_b):
    """A study's runs of one network (every scheme of a case and seed) reuse its decisions; each
    is bit for bit what it is alone (run with nothing kept), whatever ran on the network before
    it, and a different link is decided anew."""
    over = ["delay.d1=constant:0.05;jitter=normal:sigma=0.01;reorder=true;duplicate=0.02",
            "link.loss_d2=bernoulli:p=0.05"]
    sc = scenario.load(SCENARIOS / "test_b.toml", over)
    alone = {}
    for s in ("A", "B"):
        runner.forget_networks()
        alone[s] = _run(sc, case="s2", scheme=s, duration_s=2.0)
    runner.forget_networks()
    shared = [(s, _run(sc, case="s2", scheme=s, duration_s=2.0)) for s in ("A", "B", "A", "B")]
    assert len(networks._kept) == 1
    for s, got in shared:
        for key, value in alone[s].trajectory.items():
            assert np.array_equal(value, got.trajectory[key], equal_nan=True), (s, key)
        assert got.metrics["link"] == alone[s].metrics["link"]
    # Each run's report is its own: changing one changes no other.
    shared[0][1].metrics["link"]["d1"]["realised"]["counts"]["sent"] = -1
    assert shared[2][1].metrics["link"]["d1"]["realised"]["counts"]["sent"] > 0
    _run(sc, case="s2", scheme="B", duration_s=2.0, seed=3)   # another seed: another network
    assert len(networks._kept) == 2


def test_networks_kept_are_bounded_in_memory(test_b, monkeypatch):
    """The kept networks hold at most NETWORKS_BYTES; one larger than that is used and not kept."""
    sc = scenario.load(SCENARIOS / "test_b.toml")
    runner.forget_networks()
    _run(sc, case="s2", scheme="B", duration_s=2.0)
    one = next(iter(networks._kept.values())).nbytes
    assert one > 2000 * 8   # at least a release time per message and direction
    monkeypatch.setattr(networks, "NETWORKS_BYTES", int(2.5 * one))
    for seed in range(1, 5):
        _run(sc, case="s2", scheme="B", duration_s=2.0, seed=seed)
    assert len(networks._kept) == 2
    monkeypatch.setattr(networks, "NETWORKS_BYTES", one // 2)
    _run(sc, case="s2", scheme="B", duration_s=2.0, seed=9)
    assert len(networks._kept) == 0
    runner.forget_networks()
