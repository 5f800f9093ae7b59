"""A study's figures and summary: each metric against the first axis, one line per value of the
second, the spread over the seeds (and any further axis) as a band from min to max.

DIR/study.png has every metric; DIR/<metric>.png each one alone; DIR/summary.md the same numbers as
a table (mean ± standard deviation and the number of runs per point) and the runs that failed.
The seed axis is never a plotting axis: it is what the spread is over.
"""

import json
import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from teleop.studies.spec import Study  # noqa: E402

LABELS = {"rms_qdot_m": "RMS ‖q̇_m‖ [rad/s]", "rms_zdot_s": "RMS ‖ż_s‖", "rms_e_v": "RMS e_v [m/s]",
          "rms_e_w": "RMS e_ω [rad/s]", "path_length_m": "path length [m]", "final_distance_m": "final distance [m]",
          "stop_distance_m": "distance travelled in safe stop [m]", "stop_time_s": "time in safe stop [s]",
          "delay_bound": "delay bound T [s]", "dropout_s": "dropout length [s]"}


def _label(key: str) -> str:
    return LABELS.get(key, key)


def plot_axes(study: Study) -> tuple[str | None, str | None]:
    """(first, second): the first two axes other than seed (None where there is none)."""
    keys = [a.key for a in study.axes if a.key != "seed"]
    return (keys[0] if keys else None), (keys[1] if len(keys) > 1 else None)


def _values(study: Study, key: str | None) -> list:
    if key is None:
        return [None]
    return list(next(a.values for a in study.axes if a.key == key))


def _cell(v):
    """An axis value as its table column holds it (lists as their JSON text)."""
    return v if isinstance(v, (int, float, str, bool)) else json.dumps(v)


def groups(study: Study, rows: list[dict], metric: str):
    """{(second value, first value): [metric over the other axes]} of the rows that succeeded."""
    first, second = plot_axes(study)
    out: dict[tuple, list[float]] = {}
    for r in rows:
        if r["error"] is None and r[metric] is not None:
            key = (r[second] if second else None, r[first] if first else None)
            out.setdefault(key, []).append(r[metric])
    return out


def _numeric(values: list) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _draw(ax, study: Study, rows: list[dict], metric: str) -> None:
    first, second = plot_axes(study)
    xs_raw = [_cell(v) for v in _values(study, first)]
    numeric = first is not None and _numeric(xs_raw)
    xs = np.array(xs_raw, dtype=float) if numeric else np.arange(len(xs_raw))
    g = groups(study, rows, metric)
    for k, line in enumerate(_values(study, second)):
        line = _cell(line)
        stats = [g.get((line, x)) for x in xs_raw]
        have = np.array([s is not None for s in stats])
        if not have.any():
            continue
        mean = np.array([np.mean(s) if s else np.nan for s in stats])
        lo = np.array([np.min(s) if s else np.nan for s in stats])
        hi = np.array([np.max(s) if s else np.nan for s in stats])
        label = f"{second} = {line}" if second else None
        ax.plot(xs[have], mean[have], marker="o", ms=3, label=label, color=f"C{k % 10}")
        if np.any(hi[have] > lo[have]):
            ax.fill_between(xs[have], lo[have], hi[have], alpha=0.2, color=f"C{k % 10}")
    if numeric and len(xs) > 2 and np.all(xs > 0) and xs.max() / xs.min() >= 50:
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(xs, [str(x) for x in xs_raw])
    ax.set_xlabel(_label(first) if first else "")
    ax.set_ylabel(_label(metric))
    ax.grid(alpha=0.3)
    if second:
        ax.legend(fontsize=8)


def _spread(study: Study) -> str:
    first, second = plot_axes(study)
    over = [a.key for a in study.axes if a.key not in (first, second)]
    return f"band: min to max over {', '.join(over)}" if over else "one run per point"


def metric_file(metric: str) -> str:
    return metric.replace(".", "_") + ".png"


def write_figures(study: Study, rows: list[dict], out: Path) -> list[Path]:
    """study.png and one PNG per metric."""
    written = []
    n = len(study.metrics)
    cols = min(n, 2)
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(6 * cols, 4.2 * nrows), squeeze=False)
    for ax, metric in zip(axes.flat, study.metrics):
        _draw(ax, study, rows, metric)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle(f"{study.name}: {len(rows)} runs ({_spread(study)})")
    fig.tight_layout()
    path = out / "study.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    written.append(path)
    for metric in study.metrics:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        _draw(ax, study, rows, metric)
        ax.set_title(f"{study.name}: {_label(metric)} ({_spread(study)})", fontsize=10)
        fig.tight_layout()
        path = out / metric_file(metric)
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


def summary(study: Study, rows: list[dict], wall_s: float | None = None) -> str:
    """summary.md: mean ± std (n) of each metric per point of the first two axes; the failures."""
    first, second = plot_axes(study)
    failed = [r for r in rows if r["error"] is not None]
    lines = [f"# Study {study.name}", "",
             f"{len(rows)} runs of {study.size}" + (f", {len(failed)} failed" if failed else "")
             + (f", {wall_s:.1f} s wall" if wall_s is not None else "") + f"; base scenario {study.scenario.name}. "
             + f"Mean ± standard deviation over {_spread(study).removeprefix('band: min to max over ')} (n runs).", ""]
    heads = [k for k in (first, second) if k]
    lines.append("| " + " | ".join(heads + list(study.metrics)) + " |")
    lines.append("|" + "---|" * (len(heads) + len(study.metrics)))
    stats = {m: groups(study, rows, m) for m in study.metrics}
    for line in _values(study, second):
        for x in _values(study, first):
            key = (_cell(line) if second else None, _cell(x) if first else None)
            cells = [f"{v:.6g}" if isinstance(v, float) else str(_cell(v)) for v in (x, line)[:len(heads)]]
            for m in study.metrics:
                vals = stats[m].get(key)
                cells.append(f"{np.mean(vals):.4g} ± {np.std(vals):.2g} ({len(vals)})" if vals else "–")
            lines.append("| " + " | ".join(cells) + " |")
    if failed:
        lines += ["", "## Failed runs", ""]
        for r in failed[:50]:
            point = ", ".join(f"{a.key} = {r[a.key]}" for a in study.axes)
            lines.append(f"- run {r['run']} ({point}): {r['error']}")
        if len(failed) > 50:
            lines.append(f"- ... and {len(failed) - 50} more (the error column of results.parquet)")
    return "\n".join(lines) + "\n"
