"""Test C: every case and control scheme over N initial conditions and V seeds, as a study on Dask.

Writes test_c.md and figure8.png (the paper's Figure 8 metrics), and comparison.md and
comparison.png: every metric of COMPARISON_KEYS (Figure 8's, path length, task time, least channel
energy) for every scheme swept, the study of docs/schemes.md.

Run i of a case and scheme uses seed = [run] seed + i for both the initial conditions (SPEC §6
spreads) and the V draw, so every scheme sees the same N starts and networks.
"""

import sys
import time
from pathlib import Path

import numpy as np

from teleop.config import scenario
from teleop.errors import RunFailure
from teleop.results.metrics import COMPARISON_KEYS, FIGURE8_KEYS
from teleop.results.outputs import OutputError, check_target, staged, write_json
from teleop.studies import engine, spec


def summarize(rows: list[dict], cases: list[str], schemes: list[str]) -> str:
    """test_c.md: mean ± std per case and scheme, and the B-versus-A reduction of each metric."""
    lines = ["# Test C", "",
             f"{len(rows)} runs; mean ± standard deviation over the seeds of each case.", "",
             "| case | T1 | T2 | scheme | " + " | ".join(FIGURE8_KEYS) + " |",
             "|---|---|---|---|" + "---|" * len(FIGURE8_KEYS)]
    stats = {}
    for case in cases:
        for scheme in schemes:
            sel = [r for r in rows if r["case"] == case and r["scheme"] == scheme]
            means = {k: float(np.mean([r[k] for r in sel])) for k in FIGURE8_KEYS}
            stats[case, scheme] = means
            cells = [f"{means[k]:.4f} ± {np.std([r[k] for r in sel]):.4f}" for k in FIGURE8_KEYS]
            lines.append(f"| {case} | {sel[0]['T1']:g} | {sel[0]['T2']:g} | {scheme} | " + " | ".join(cells) + " |")
    if "A" in schemes and "B" in schemes:
        lines += ["", "## Setting B against Setting A (reduction of the mean; positive = B lower)", "",
                  "| case | " + " | ".join(FIGURE8_KEYS) + " | B lower in every run (e_ω) |",
                  "|---|" + "---|" * (len(FIGURE8_KEYS) + 1)]
        for case in cases:
            a, b = stats[case, "A"], stats[case, "B"]
            red = [f"{100 * (1 - b[k] / a[k]):+.1f} %" for k in FIGURE8_KEYS]
            ra = {r["seed"]: r["rms_e_w"] for r in rows if r["case"] == case and r["scheme"] == "A"}
            rb = {r["seed"]: r["rms_e_w"] for r in rows if r["case"] == case and r["scheme"] == "B"}
            every = all(rb[s] < ra[s] for s in ra)
            lines.append(f"| {case} | " + " | ".join(red) + f" | {'yes' if every else 'no'} |")
    return "\n".join(lines) + "\n"


ACTIVE_TOL_J = 1e-6


def comparison(rows: list[dict], cases: list[str], schemes: list[str]) -> str:
    """comparison.md: per case, each scheme's mean (± std) of every COMPARISON_KEYS metric, and
    in how many of its runs the channel generated energy (least channel energy below
    −ACTIVE_TOL_J: rounding, not the link, below that)."""
    lines = ["| case | T1 | T2 | scheme | " + " | ".join(COMPARISON_KEYS) + " | active runs |",
             "|---|---|---|---|" + "---|" * (len(COMPARISON_KEYS) + 1)]
    for case in cases:
        for scheme in schemes:
            sel = [r for r in rows if r["case"] == case and r["scheme"] == scheme]
            cells = [f"{np.mean([r[k] for r in sel]):.4g} ± {np.std([r[k] for r in sel]):.2g}" for k in COMPARISON_KEYS]
            active = sum(r["channel_energy_min_J"] < -ACTIVE_TOL_J for r in sel)
            lines.append(f"| {case} | {sel[0]['T1']:g} | {sel[0]['T2']:g} | {scheme} | " + " | ".join(cells)
                         + f" | {active}/{len(sel)} |")
    return "\n".join(lines) + "\n"


def study(path: Path, overrides: list[str], seeds: int | None, duration_s: float | None) -> spec.Study:
    """Test C as a study: the scenario's [sweep] cases × schemes × seeds [run] seed + i, the
    initial conditions drawn from each seed (scenarios/studies/test_c.toml is this study as a file)."""
    sc = scenario.load(path, overrides)
    n_seeds = sc.sweep.seeds if seeds is None else seeds
    if n_seeds < 1:
        raise OutputError(f"--seeds must be ≥ 1, got {n_seeds}")
    axes = (spec.Axis("case", tuple(sc.sweep.cases)), spec.Axis("scheme", tuple(sc.sweep.schemes)),
            spec.Axis("seed", tuple(sc.run.seed + i for i in range(n_seeds))))
    return spec.Study(name=sc.name, source="", scenario=Path(path), overrides=tuple(overrides),
                      duration_s=duration_s, metrics=tuple(dict.fromkeys(COMPARISON_KEYS + ("final_distance_m",))),
                      axes=axes, perturb_initial=True)


def run_sweep(path: Path, overrides: list[str], out: Path, seeds: int | None, jobs: int | None, duration_s: float | None,
              force: bool, cluster: str | None = None) -> list[dict]:
    """test_c.json (every row), test_c.md (the table) and figure8.png in out, written whole or
    not at all; the runs are those of the Test C study, on `jobs` local workers (or `cluster`)."""
    check_target(out, force)
    if jobs is not None and jobs < 1:
        raise OutputError(f"--workers must be ≥ 1, got {jobs}")
    st = study(path, overrides, seeds, duration_s)
    runs = spec.resolve(st)   # every run validated before any starts
    cases, schemes = list(st.axes[0].values), list(st.axes[1].values)
    print(f"Test C: {len(cases)} cases × {len(schemes)} schemes × {len(st.axes[2].values)} seeds = {len(runs)} runs "
          f"on {f'{jobs} workers' if jobs else 'a worker per CPU'}", file=sys.stderr)
    t0 = time.perf_counter()
    with staged(out, force) as stage:
        outcome = engine.run_study(st, stage, cluster=cluster, workers=jobs, figures=False, runs=runs,
                                   imports=("teleop.results.figures",))
        failed = [r for r in outcome.rows if r["error"] is not None]
        if failed:
            raise RunFailure(f"Test C: {len(failed)} runs failed, the first ({failed[0]['case']} "
                               f"{failed[0]['scheme']} seed {failed[0]['seed']}): {failed[0]['error']}")
        rows = [{k: v for k, v in r.items() if k not in ("run", "run_id", "worker", "error")} for r in outcome.rows]
        elapsed = time.perf_counter() - t0
        write_json(stage / "test_c.json", {"wall_s": elapsed, "jobs": jobs, "rows": rows})
        (stage / "test_c.md").write_text(summarize(rows, cases, schemes))
        from teleop.results import figures

        figures.figure8(rows, cases, schemes, stage / "figure8.png")
        (stage / "comparison.md").write_text(comparison(rows, cases, schemes))
        figures.comparison(rows, cases, schemes, stage / "comparison.png")
    print(f"{len(rows)} runs in {elapsed:.1f} s -> {out}", file=sys.stderr)
    return rows
