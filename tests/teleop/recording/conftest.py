from pathlib import Path

import pytest

from teleop.apps.cli import main as teleop_main

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"


@pytest.fixture(scope="session")
def launched(tmp_path_factory) -> Path:
    """One short lockstep launch of Test B s2 (2 s) with its recording saved, shared by the tests
    that only read it: its output directory, named after the run id."""
    out = tmp_path_factory.mktemp("recording") / "rec-a"
    assert teleop_main(["launch", str(SCENARIO), "--case", "s2", "--scheme", "B", "--duration", "2", "--clock", "lockstep",
                        "--out", str(out), "--run-id", out.name, "--rerun", "save"]) == 0
    return out
