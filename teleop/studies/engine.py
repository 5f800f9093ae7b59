"""A study from its file to its outputs: resolve every run, skip the finished ones (--resume), run
the rest on the cluster, write each row as it comes, then the figures and the summary.

    DIR/study.json        what the study is (--resume checks it is the same study)
    DIR/results.parquet   one row per run (teleop.studies.table)
    DIR/study.png, DIR/<metric>.png, DIR/summary.md    (teleop.studies.plots)
"""

import importlib
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from teleop.studies import spec, table, tasks


@dataclass(frozen=True)
class Outcome:
    rows: list[dict]     # every row of the table, in the study's order
    ran: int             # runs done by this invocation
    skipped: int         # runs already in the table (--resume)
    failed: int          # rows with an error
    wall_s: float        # of this invocation's runs, cluster start included


class Progress:
    """A progress bar on stderr: runs done, rate, ETA, failures."""

    def __init__(self, total: int, stream=sys.stderr):
        self.total, self.stream, self.t0, self.done, self.failed = total, stream, time.perf_counter(), 0, 0

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self._draw()

    def step(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        self._draw()

    def _draw(self) -> None:
        width = 30
        filled = int(width * self.done / self.total) if self.total else width
        elapsed = time.perf_counter() - self.t0
        rate = self.done / elapsed if elapsed > 0 and self.done else 0.0
        eta = f"ETA {(self.total - self.done) / rate:.0f} s" if rate else "ETA -"
        fails = f", {self.failed} failed" if self.failed else ""
        self.stream.write(f"\r  [{'#' * filled}{'.' * (width - filled)}] {self.done}/{self.total} runs, "
                          f"{rate:.2f} runs/s, {eta}, {elapsed:.0f} s{fails}  ")
        if self.done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def axis_cells(study: spec.Study, schema):
    types = {a.key: schema.field(a.key).type for a in study.axes}
    return lambda run: {k: table.axis_cell(v, types[k]) for k, v in run.point}


def run_study(study: spec.Study, out: Path, resume: bool = False, cluster: str | None = None,
              workers: int | None = None, force: bool = False, figures: bool = True,
              runs: list[spec.Run] | None = None, imports: tuple[str, ...] = ()) -> Outcome:
    """Run (or finish, with resume) the study into out. Every run is resolved first: a bad study
    raises StudyError before anything is written or started. imports: modules the caller's own
    outputs need, imported while the cluster starts, with the figures' (matplotlib: ~0.5 s)."""
    runs = spec.resolve(study) if runs is None else runs
    schema = table.schema({a.key: a.values for a in study.axes}, study.metrics)
    if workers is not None and workers < 1:
        raise tasks.ClusterError(f"--workers must be ≥ 1, got {workers}")
    results = table.Table(out, schema, study.describe(), resume=resume, force=force)
    done = results.finished() if resume else set()
    todo = [r for r in runs if r.run_id not in done]
    where = cluster or (f"a local cluster of {workers} workers" if workers else "a local cluster, one worker per CPU")
    print(f"study {study.name}: {len(runs)} runs ({' × '.join(f'{len(a.values)} {a.key}' for a in study.axes)})"
          + (f", {len(runs) - len(todo)} already done" if resume else "") + f", {len(todo)} to run on {where}",
          file=sys.stderr)
    t0 = time.perf_counter()
    if todo:
        modules = imports + (("teleop.studies.plots",) if figures else ())
        load = (lambda: [importlib.import_module(m) for m in modules]) if modules else None
        with tasks.connect(cluster, workers, warm=todo[0].spec, meanwhile=load) as client:
            results.open()   # the cluster is there: from here on the study writes
            n = tasks.warm_workers(client, todo[0].spec)
            print(f"  {n} workers ready ({time.perf_counter() - t0:.1f} s: cluster and kernels)", file=sys.stderr)
            bar = Progress(len(todo))
            bar.start()
            for row in tasks.execute(client, todo, study.metrics, axis_cells(study, schema), n):
                results.append(row)
                bar.step(row["error"] is not None)
    else:
        results.open()
    wall = time.perf_counter() - t0
    results.close()
    rows = results.read().to_pylist()
    if figures:
        from teleop.studies import plots

        plots.write_figures(study, rows, out)
        (out / "summary.md").write_text(plots.summary(study, rows, wall))
    n_failed = sum(r["error"] is not None for r in rows)
    print(f"{len(todo)} runs in {wall:.1f} s" + (f", {n_failed} failed (their errors: summary.md)" if n_failed else "")
          + f" -> {out / table.RESULTS}", file=sys.stderr)
    return Outcome(rows, len(todo), len(runs) - len(todo), n_failed, wall)
