"""What a run leaves on disk: metrics.json, trajectory.npz and the figures."""

from pathlib import Path

import numpy as np

from teleop.config import stability
from teleop.config.system import RunSpec
from teleop.results.outputs import staged, write_json, write_npz


def run_metadata(rs: RunSpec) -> dict:

    T1, T2 = rs.bounds
    # α_m, α_s are the paper's scheme's damping (A, B, pd); other schemes have none.
    alpha_m, alpha_s = stability.damping(rs.scenario, rs.scheme, T1, T2) if rs.scheme in ("A", "B", "pd") else (None, None)
    return {"scenario": rs.scenario.name, "case": rs.case, "scheme": rs.scheme, "T1": T1, "T2": T2,
            "alpha_m": alpha_m, "alpha_s": alpha_s, "seed": rs.seed, "duration": rs.duration_s}


def write_run(out: Path, rs: RunSpec, traj: dict[str, np.ndarray], metrics: dict, force: bool,
              extra: dict | None = None, also=None, figures: bool = True) -> None:
    """also(stage), if given, writes more into the run directory before it is complete. The
    figures (matplotlib, imported only then) take longer to draw than the run takes to simulate."""
    with staged(out, force) as stage:
        write_json(stage / "metrics.json", {**run_metadata(rs), **metrics, **(extra or {})})
        write_npz(stage / "trajectory.npz", traj)
        if figures:
            from teleop.results.figures import run_figures

            run_figures(traj, stage, f"{rs.scenario.name} {rs.case} scheme {rs.scheme}",
                        rs.scenario.coupling.k_g)
        if also is not None:
            also(stage)
