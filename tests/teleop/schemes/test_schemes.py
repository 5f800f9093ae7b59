"""Control schemes: found by name (built-in and installed), selected by --scheme, their tables
checked; the paper's scheme and P+d through the interface are the paper's laws."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from teleop import schemes
from teleop.config import scenario, system
from teleop.config.scenario import ScenarioError
from teleop.runners import inprocess as runner

ROOT = Path(__file__).resolve().parents[3]
TEST_B = ROOT / "scenarios" / "test_b.toml"
TELEOP = [sys.executable, "-m", "teleop.apps.cli"]


@pytest.fixture(scope="module")
def p_scheme(tmp_path_factory) -> dict:
    """examples/p_scheme installed (pip, no network) into a target directory that the child
    processes get on their path: its entry point is visible there and only there."""
    target, source = tmp_path_factory.mktemp("site"), tmp_path_factory.mktemp("src") / "p_scheme"
    shutil.copytree(ROOT / "examples" / "p_scheme", source)   # the build writes beside the sources: not in the tree
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-build-isolation",
                    "--target", str(target), str(source)], check=True,
                   stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert (target / "p_scheme" / "__init__.py").exists()
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(target), os.environ.get("PYTHONPATH", "")])}


def teleop(*args, env=None, cwd=ROOT) -> subprocess.CompletedProcess:
    return subprocess.run([*TELEOP, *map(str, args)], capture_output=True, text=True, env=env, cwd=cwd, timeout=600)


def _error_lines(res: subprocess.CompletedProcess) -> int:
    """Lines of stderr that report an error (a first run also says that it compiles)."""
    return sum("error" in line for line in res.stderr.splitlines())


def test_builtin_schemes_are_listed_a_line_each() -> None:
    res = teleop("schemes")
    assert res.returncode == 0, res.stderr
    names = [line.split()[0] for line in res.stdout.splitlines()]
    assert names[:3] == ["A", "B", "pd"] and set(schemes.builtin()) <= set(names)
    assert all(len(line.split(maxsplit=1)) == 2 for line in res.stdout.splitlines())


def test_unknown_scheme_is_exit_2_listing_the_known_ones(tmp_path: Path) -> None:
    res = teleop("simulate", TEST_B, "--scheme", "nope", "--duration", "0.1", "--out", tmp_path / "run")
    assert res.returncode == 2
    assert _error_lines(res) == 1 and "unknown scheme 'nope'" in res.stderr
    for name in schemes.builtin():
        assert name in res.stderr
    assert not (tmp_path / "run").exists()


def test_the_external_example_is_discovered_and_runs(p_scheme: dict, tmp_path: Path) -> None:
    res = teleop("schemes", env=p_scheme)
    assert res.returncode == 0, res.stderr
    assert any(line.split()[0] == "p" and "[schemes.p]" in line for line in res.stdout.splitlines())
    out = tmp_path / "run"
    res = teleop("simulate", TEST_B, "--scheme", "p", "--set", "schemes.p.K_m=1.8", "--set", "schemes.p.K_s=30.0",
                 "--duration", "2", "--out", out, env=p_scheme)
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["scheme"] == "p" and np.isfinite(m["rms_e_v"])
    traj = np.load(out / "trajectory.npz")
    # The scheme's own signal: its leader law's e_m is (8) of what the leader used.
    np.testing.assert_allclose(traj["e_m"], traj["used1"][:, :2] - traj["q_m"], atol=1e-12)
    # Without the package on the path the name is unknown again.
    res = teleop("simulate", TEST_B, "--scheme", "p", "--duration", "0.1", "--out", tmp_path / "again")
    assert res.returncode == 2 and "unknown scheme 'p'" in res.stderr


def test_a_scheme_whose_table_misses_a_parameter_names_it(p_scheme: dict, tmp_path: Path) -> None:
    res = teleop("simulate", TEST_B, "--scheme", "p", "--set", "schemes.p.K_m=1.8", "--duration", "0.1",
                 "--out", tmp_path / "run", env=p_scheme)
    assert res.returncode == 2
    assert "[schemes.p]" in res.stderr and "missing key K_s" in res.stderr and _error_lines(res) == 1
    res = teleop("simulate", TEST_B, "--scheme", "p", "--duration", "0.1", "--out", tmp_path / "run", env=p_scheme)
    assert res.returncode == 2 and "[schemes.p]: missing table" in res.stderr


def test_scheme_selected_in_the_scenario_and_the_old_keys_refused(tmp_path: Path) -> None:
    sc = scenario.load(TEST_B, ["control.scheme=pd"])
    assert system.spec(sc).scheme == "pd"
    with pytest.raises(ScenarioError, match="unknown key \\[run\\] setting \\(moved to \\[control\\] scheme\\)"):
        scenario.load(_extending(tmp_path, '[run]\nsetting = "B"\n'))
    with pytest.raises(ScenarioError, match="unknown key \\[sweep\\] settings \\(renamed \\[sweep\\] schemes\\)"):
        scenario.load(_extending(tmp_path, '[sweep]\nsettings = ["A", "B"]\n'))
    assert scenario.load(_extending(tmp_path, '[sweep]\nschemes = ["A", "wave"]\n')).sweep.schemes == ("A", "wave")


def _extending(tmp_path: Path, text: str) -> Path:
    """A scenario file: Test B's with `text` added."""
    path = tmp_path / "old.toml"
    path.write_text(f'extends = "{TEST_B}"\n{text}')
    return path


@pytest.mark.parametrize("name", ["A", "B", "pd"])
def test_same_seed_same_run(name: str, test_c) -> None:
    rs = system.spec(test_c, "s3", name, seed=4, duration_s=2.0, perturb_initial=True)
    a, b = runner.simulate(rs).trajectory, runner.simulate(rs).trajectory
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=f"{name}: {key}")


def test_the_paper_laws_are_shared_by_A_B_and_pd() -> None:
    known = schemes.builtin()
    assert known["A"].leader.law is known["B"].leader.law is known["pd"].leader.law
    assert runner.run_kernel(known["A"]) is runner.run_kernel(known["pd"])
