"""The classic baselines: wave variables keep the channel passive under a constant delay for any
b > 0; TDPA's observers stay ≥ 0 under a time-varying delay where the uncompensated channel's
do not; and the paper's scheme and P+d through the interface give today's Test C table."""

import re
from pathlib import Path

import numpy as np
import pytest

from teleop.config import scenario, system
from teleop.results.metrics import channel_energy
from teleop.runners import inprocess as runner
from teleop.studies.sweep import summarize

ROOT = Path(__file__).resolve().parents[3]
TEST_C = ROOT / "scenarios" / "test_c.toml"


def run(scheme: str, overrides=(), case: str = "s4", seconds: float = 10.0, seed: int = 2):
    sc = scenario.load(TEST_C, list(overrides))
    return runner.simulate(system.spec(sc, case, scheme, seed, seconds, perturb_initial=True))


@pytest.mark.parametrize("b", [0.5, 30.0, 2000.0])
def test_wave_channel_is_passive_under_a_constant_delay(b: float) -> None:
    r = run("wave", ["delay.shape=constant", f"schemes.wave.b=[{b}, {b}]"])
    E = channel_energy(r.trajectory, 1.0, 1e-3)
    scale = max(1.0, float(np.max(np.abs(E))))
    assert np.min(E) >= -1e-9 * scale, (b, np.min(E))
    assert r.metrics["channel_energy_min_J"] == np.min(E)
    # (The sites' split observers are stricter: energy that enters a port and leaves by the same
    # one, a reflection, counts against them; at large b the leader's reflects.)
    assert np.isfinite(r.metrics["rms_e_v"]) and r.metrics["rms_e_v"] < 2.0


def test_tdpa_keeps_the_observed_energy_nonnegative_where_the_bare_channel_does_not() -> None:
    bare = run("tdpa", ["schemes.tdpa.pc=0.0"])   # the sine delays of Test C, |ḋ| up to 0.31 T
    tdpa = run("tdpa")
    assert min(bare.metrics["observed_energy_min_J"].values()) < -1e-3
    for site, value in tdpa.metrics["observed_energy_min_J"].items():
        assert value >= -1e-9, (site, value)
    assert np.all(tdpa.trajectory["E_obs1"] >= -1e-9) and np.all(tdpa.trajectory["E_obs2"] >= -1e-9)


def test_tdpa_without_its_controllers_is_p_plus_d() -> None:
    """The same gains and damping as the baseline: only the passivity layer differs."""
    bare, pd = run("tdpa", ["schemes.tdpa.pc=0.0"], seconds=5.0), run("pd", seconds=5.0)
    for key in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"):
        assert bare.metrics[key] == pytest.approx(pd.metrics[key], rel=1e-9), key


@pytest.mark.parametrize("name", ["wave", "tdpa"])
def test_same_seed_same_run(name: str) -> None:
    a, b = run(name, seconds=2.0).trajectory, run(name, seconds=2.0).trajectory
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: {key}")


@pytest.mark.slow
def test_paper_scheme_and_pd_reproduce_the_test_c_table() -> None:
    """The s2 rows of docs/test_c.md (made before the interface existed), to the printed digit."""
    sc = scenario.load(TEST_C)
    rows = []
    for scheme in ("A", "B", "pd"):
        for i in range(sc.sweep.seeds):
            rs = system.spec(sc, "s2", scheme, sc.run.seed + i, perturb_initial=True)
            rows.append({"case": "s2", "scheme": scheme, "seed": rs.seed, "T1": 0.5, "T2": 0.3,
                         **runner.simulate(rs).metrics})
    got = [line for line in summarize(rows, ["s2"], ["A", "B", "pd"]).splitlines() if line.startswith("| s2 | 0.5")]
    table = (ROOT / "docs" / "test_c.md").read_text()
    want = [line for line in table.splitlines() if re.match(r"\| s2 \| 0\.5 \| 0\.3 \| (A|B|pd) \|", line)]
    assert got == want
