from pathlib import Path

import pytest

from teleop import scenario

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"


@pytest.fixture(scope="session")
def test_b():
    return scenario.load(SCENARIOS / "test_b.toml")


@pytest.fixture(scope="session")
def test_c():
    return scenario.load(SCENARIOS / "test_c.toml")
