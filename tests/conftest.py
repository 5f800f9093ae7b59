from pathlib import Path

import pytest
import tiers
from hypothesis import settings

from teleop.config import scenario

# Property tests draw from a fixed seed (same run, same examples), keep no example database in
# the checkout, and time no example (this host is shared: a slow example is not a failure).
settings.register_profile("teleop", derandomize=True, database=None, deadline=None)
settings.load_profile("teleop")

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session")
def test_b():
    return scenario.load(SCENARIOS / "test_b.toml")


@pytest.fixture(scope="session")
def test_c():
    return scenario.load(SCENARIOS / "test_c.toml")


def _same_trajectory(got: dict, ref: dict) -> None:
    """Every array of ref equal in got, bit for bit (NaN equal to NaN); the first differing tick named."""
    import numpy as np

    for key in ref:
        x, y = np.asarray(got[key]), np.asarray(ref[key])
        assert x.shape == y.shape, key
        eq = (x == y) | (np.isnan(x) & np.isnan(y))
        bad = np.flatnonzero(~eq.reshape(len(x), -1).all(axis=1))
        assert bad.size == 0, f"{key} differs first at tick {bad[0]}: {x[bad[0]]!r} vs {y[bad[0]]!r}"


@pytest.fixture(scope="session")
def same_trajectory():
    """same_trajectory(got, ref): a networked run's arrays against the in-process twin's."""
    return _same_trajectory


def pytest_collection_modifyitems(config, items):
    """The tiers (tests/helpers/tiers.py): real-time and slow tests marked for `make check`."""
    for item in items:
        if tiers.named(item.nodeid, tiers.REALTIME):
            item.add_marker(pytest.mark.realtime)
        if tiers.named(item.nodeid, tiers.SLOW):
            item.add_marker(pytest.mark.slow)
