"""Test C: every case and setting over N initial conditions and V seeds, on several cores.

Run i of a case and setting uses seed = [run] seed + i for both the initial conditions (SPEC §6
spreads) and the V draw, so every setting sees the same N starts and networks.
"""

import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from teleop import figures, report, runner, system
from teleop.metrics import FIGURE8_KEYS
from teleop.outputs import OutputError, check_target, staged, write_json
from teleop.scenario import Scenario


def _one(sc: Scenario, case: str, setting: str, seed: int, duration_s: float | None) -> dict:
    rs = system.spec(sc, case, setting, seed, duration_s, perturb_initial=True)
    m = runner.simulate(rs).metrics
    return {**report.run_metadata(rs), **m}


def _progress(done: int, total: int, t0: float) -> None:
    width = 30
    filled = int(width * done / total)
    sys.stderr.write(f"\r  [{'#' * filled}{'.' * (width - filled)}] {done}/{total} runs, {time.perf_counter() - t0:.1f} s")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def summarize(rows: list[dict], cases: list[str], settings: list[str]) -> str:
    """test_c.md: mean ± std per case and setting, and the B-versus-A reduction of each metric."""
    lines = ["# Test C", "",
             f"{len(rows)} runs; mean ± standard deviation over the seeds of each case.", "",
             "| case | T1 | T2 | setting | " + " | ".join(FIGURE8_KEYS) + " |",
             "|---|---|---|---|" + "---|" * len(FIGURE8_KEYS)]
    stats = {}
    for case in cases:
        for setting in settings:
            sel = [r for r in rows if r["case"] == case and r["setting"] == setting]
            means = {k: float(np.mean([r[k] for r in sel])) for k in FIGURE8_KEYS}
            stats[case, setting] = means
            cells = [f"{means[k]:.4f} ± {np.std([r[k] for r in sel]):.4f}" for k in FIGURE8_KEYS]
            lines.append(f"| {case} | {sel[0]['T1']:g} | {sel[0]['T2']:g} | {setting} | " + " | ".join(cells) + " |")
    if "A" in settings and "B" in settings:
        lines += ["", "## Setting B against Setting A (reduction of the mean; positive = B lower)", "",
                  "| case | " + " | ".join(FIGURE8_KEYS) + " | B lower in every run (e_ω) |",
                  "|---|" + "---|" * (len(FIGURE8_KEYS) + 1)]
        for case in cases:
            a, b = stats[case, "A"], stats[case, "B"]
            red = [f"{100 * (1 - b[k] / a[k]):+.1f} %" for k in FIGURE8_KEYS]
            ra = {r["seed"]: r["rms_e_w"] for r in rows if r["case"] == case and r["setting"] == "A"}
            rb = {r["seed"]: r["rms_e_w"] for r in rows if r["case"] == case and r["setting"] == "B"}
            every = all(rb[s] < ra[s] for s in ra)
            lines.append(f"| {case} | " + " | ".join(red) + f" | {'yes' if every else 'no'} |")
    return "\n".join(lines) + "\n"


def run_sweep(sc: Scenario, out: Path, seeds: int | None, jobs: int, duration_s: float | None, force: bool) -> list[dict]:
    check_target(out, force)
    n_seeds = sc.sweep.seeds if seeds is None else seeds
    if n_seeds < 1 or jobs < 1:
        raise OutputError(f"--seeds and --jobs must be ≥ 1, got {n_seeds} and {jobs}")
    cases, settings = list(sc.sweep.cases), list(sc.sweep.settings)
    for case in cases:  # validate every profile up front, before starting workers
        system.link(system.spec(sc, case, settings[0], sc.run.seed, duration_s))
    tasks = [(case, setting, sc.run.seed + i) for case in cases for setting in settings for i in range(n_seeds)]
    rows: list[dict] = []
    t0 = time.perf_counter()
    print(f"Test C: {len(cases)} cases × {len(settings)} settings × {n_seeds} seeds = {len(tasks)} runs on {jobs} workers",
          file=sys.stderr)
    if jobs == 1:
        for k, task in enumerate(tasks):
            rows.append(_one(sc, *task, duration_s))
            _progress(k + 1, len(tasks), t0)
    else:
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
            futures = [pool.submit(_one, sc, *task, duration_s) for task in tasks]
            for k, fut in enumerate(as_completed(futures)):
                rows.append(fut.result())
                _progress(k + 1, len(tasks), t0)
    order = {t: i for i, t in enumerate(tasks)}
    rows.sort(key=lambda r: order[r["case"], r["setting"], r["seed"]])
    elapsed = time.perf_counter() - t0
    with staged(out, force) as stage:
        write_json(stage / "test_c.json", {"wall_s": elapsed, "jobs": jobs, "rows": rows})
        (stage / "test_c.md").write_text(summarize(rows, cases, settings))
        figures.figure8(rows, cases, settings, stage / "figure8.png")
    print(f"{len(rows)} runs in {elapsed:.1f} s -> {out}", file=sys.stderr)
    return rows
