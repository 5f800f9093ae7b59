"""What a run leaves on disk: metrics.json, trajectory.npz and the figures."""

from pathlib import Path

import numpy as np

from teleop import figures
from teleop.outputs import staged, write_json, write_npz
from teleop.system import RunSpec


def run_metadata(rs: RunSpec) -> dict:
    from teleop import stability

    T1, T2 = rs.bounds
    alpha_m, alpha_s = stability.damping(rs.scenario, rs.setting, T1, T2)
    return {"scenario": rs.scenario.name, "case": rs.case, "setting": rs.setting, "T1": T1, "T2": T2,
            "alpha_m": alpha_m, "alpha_s": alpha_s, "seed": rs.seed, "duration": rs.duration_s}


def write_run(out: Path, rs: RunSpec, traj: dict[str, np.ndarray], metrics: dict, force: bool,
              extra: dict | None = None, also=None) -> None:
    """also(stage), if given, writes more into the run directory before it is complete."""
    with staged(out, force) as stage:
        write_json(stage / "metrics.json", {**run_metadata(rs), **metrics, **(extra or {})})
        write_npz(stage / "trajectory.npz", traj)
        figures.run_figures(traj, stage, f"{rs.scenario.name} {rs.case} setting {rs.setting}",
                            rs.scenario.coupling.k_g)
        if also is not None:
            also(stage)
