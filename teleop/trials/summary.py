"""A trial's figure and summary, per condition across participants, from its table.

DIR/trials.png: one panel per metric, the conditions in the trial's order along x, a dot per
participant's completed run (the participants told apart by colour) and the mean as a bar; under
each condition how many of its runs completed and how many failed. DIR/summary.md: the same as a
table (mean ± standard deviation, number of completed runs) and the failed runs with their errors.
Both are written aside and renamed, so a reader never sees half of one.

The metrics drawn: [trial] metrics; else the task's columns (`task_*`) the table has; else
DEFAULT_METRICS.
"""

import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from teleop.results.outputs import write_text_atomic  # noqa: E402
from teleop.studies.plots import LABELS  # noqa: E402
from teleop.trials.table import TASK  # noqa: E402

FIGURE = "trials.png"
TRIAL_LABELS = {
    **{f"{d}_{key}": f"{d} {what}" for d in ("d1", "d2") for key, what in (
        ("delay_ms_mean", "delay, mean [ms]"), ("delay_ms_p99", "delay, p99 [ms]"),
        ("delay_error_ms_p99", "achieved − imposed delay, p99 [ms]"), ("loss_rate", "loss rate"),
        ("lost", "messages lost"), ("sent", "messages sent"), ("delivered", "messages delivered"))},
    **{f"{site}_{key}": f"{site} {what}" for site in ("leader", "follower") for key, what in (
        ("safe_stops", "safe stops"), ("safe_stop_s", "time in safe stop [s]"),
        ("lateness_ms_p99", "tick lateness, p99 [ms]"))},
}
SUMMARY = "summary.md"
DEFAULT_METRICS = ("rms_e_w", "path_length_m", "follower_safe_stops")


def metrics_of(described: dict, rows: list[dict]) -> list[str]:
    """The columns the figure draws (the module's docstring says which)."""
    if described["metrics"]:
        return list(described["metrics"])
    numeric = sorted({k for r in rows for k, v in r.items() if k.startswith(TASK)
                      and isinstance(v, (int, float)) and not isinstance(v, bool)})
    return numeric or list(DEFAULT_METRICS)


def _values(rows: list[dict], condition: str, metric: str) -> list[tuple[str, float]]:
    """(participant, value) of the condition's completed runs that have the metric."""
    return [(r["participant"], float(r[metric])) for r in rows
            if r["condition"] == condition and r["error"] is None and isinstance(r.get(metric), (int, float))]


def _counts(rows: list[dict], condition: str) -> tuple[int, int]:
    mine = [r for r in rows if r["condition"] == condition]
    failed = sum(r["error"] is not None for r in mine)
    return len(mine) - failed, failed


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _save(fig, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    os.replace(tmp, path)


def write_figure(out: Path, described: dict, rows: list[dict]) -> Path:
    names = [c["name"] for c in described["conditions"]]
    metrics = metrics_of(described, rows)
    participants = sorted({r["participant"] for r in rows})
    colour = {p: f"C{k % 10}" for k, p in enumerate(participants)}
    x = np.arange(len(names))
    fig, axes = plt.subplots(len(metrics), 1, figsize=(max(6.0, 1.1 * len(names) + 2), 3.2 * len(metrics)),
                             squeeze=False, sharex=True)
    for ax, metric in zip(axes[:, 0], metrics):
        for k, name in enumerate(names):
            got = _values(rows, name, metric)
            if not got:
                continue
            ys = np.array([v for _, v in got])
            ax.bar(k, ys.mean(), width=0.6, color="0.85", edgecolor="0.5", zorder=1)
            spread = np.linspace(-0.15, 0.15, len(got)) if len(got) > 1 else np.zeros(1)
            ax.scatter(k + spread, ys, s=18, c=[colour[p] for p, _ in got], zorder=2)
        ax.set_ylabel(LABELS.get(metric) or TRIAL_LABELS.get(metric, metric), fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    ticks = []
    for name in names:
        done, failed = _counts(rows, name)
        ticks.append(f"{name}\n{done} done" + (f", {failed} failed" if failed else ""))
    axes[-1, 0].set_xticks(x, ticks, rotation=30, ha="right", fontsize=8)
    if 1 < len(participants) <= 12:
        handles = [plt.Line2D([], [], ls="", marker="o", ms=4, color=colour[p]) for p in participants]
        axes[0, 0].legend(handles, participants, fontsize=7, ncol=min(len(participants), 6), loc="upper left")
    failed = sum(r["error"] is not None for r in rows)
    fig.suptitle(f"trial {described['name']}: {_count(len(participants), 'participant')}, {_count(len(rows), 'run')}"
                 + (f" ({failed} failed)" if failed else "") + "; bar: mean, dot: a participant", fontsize=10)
    fig.tight_layout()
    path = out / FIGURE
    _save(fig, path)
    return path


def summary(described: dict, rows: list[dict]) -> str:
    names = [c["name"] for c in described["conditions"]]
    metrics = metrics_of(described, rows)
    participants = sorted({r["participant"] for r in rows})
    lines = [f"# Trial {described['name']}", "",
             f"{_count(len(participants), 'participant')} ({', '.join(participants) or 'none yet'}), "
             f"{_count(len(rows), 'run')} of {_count(len(names), 'condition')}. Mean ± standard deviation over the completed runs (n).", "",
             "| condition | completed | failed | " + " | ".join(metrics) + " |",
             "|" + "---|" * (3 + len(metrics))]
    for name in names:
        done, failed = _counts(rows, name)
        cells = [name, str(done), str(failed)]
        for metric in metrics:
            ys = [v for _, v in _values(rows, name, metric)]
            cells.append(f"{np.mean(ys):.4g} ± {np.std(ys):.2g} ({len(ys)})" if ys else "–")
        lines.append("| " + " | ".join(cells) + " |")
    failures = [r for r in rows if r["error"] is not None]
    if failures:
        lines += ["", "## Failed runs", ""]
        lines += [f"- {r['participant']}, {r['condition']} (position {r['position']}): {r['error']}" for r in failures]
    return "\n".join(lines) + "\n"


def write(out: Path, described: dict, rows: list[dict]) -> list[Path]:
    """DIR/trials.png and DIR/summary.md of the rows so far."""
    figure = write_figure(out, described, rows)
    write_text_atomic(out / SUMMARY, summary(described, rows))
    return [figure, out / SUMMARY]
