"""PNG figures of a run (like the paper's Figures 5-7) and of Test C (Figure 8 A-D)."""

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from teleop.results.metrics import COMPARISON_KEYS, FIGURE8_KEYS  # noqa: E402


def _pair(ax, t, a, b, labels, ylabel):
    for k in range(2):
        ax.plot(t, a[:, k], lw=0.9, label=labels[0][k])
        ax.plot(t, b[:, k], lw=0.9, ls="--", label=labels[1][k])
    ax.set_ylabel(ylabel)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.grid(alpha=0.3)


def run_figures(traj: dict[str, np.ndarray], out_dir: Path, title: str, k_g: float) -> list[Path]:
    """evolution.png (Figures 5-6: coordination, r (or e, for a scheme without r), control actions,
    velocities), weights.png (Figure 7, for a scheme that records ‖Ŵ‖) and path.png."""
    t = traj["t"]
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    _pair(axes[0], t, k_g * traj["q_m"], traj["z_s"], (("k_g q_m1", "k_g q_m2"), ("z_s1 (v)", "z_s2 (ω)")),
          "coordination")
    err = "r" if "r_m" in traj and "r_s" in traj else "e"   # the paper's r; any scheme's e (site-computed or its own)
    if f"{err}_m" in traj and f"{err}_s" in traj:
        _pair(axes[1], t, traj[f"{err}_m"], traj[f"{err}_s"], ((f"{err}_m1", f"{err}_m2"), (f"{err}_s1", f"{err}_s2")),
              f"{err}_m, {err}_s")
    axes[2].plot(t, traj["tau_m"][:, 0], lw=0.8, label="τ_m1 [N m]")
    axes[2].plot(t, traj["tau_m"][:, 1], lw=0.8, label="τ_m2 [N m]")
    axes[2].plot(t, traj["u_s"][:, 0] / 30, lw=0.8, label="u_s1 / 30 [N]")
    axes[2].plot(t, traj["u_s"][:, 1] / 30, lw=0.8, label="u_s2 / 30 [N m]")
    axes[2].set_ylabel("control actions")
    axes[2].legend(fontsize=7, ncol=4, loc="upper right")
    axes[2].grid(alpha=0.3)
    _pair(axes[3], t, traj["qdot_m"], traj["zdot_s"], (("q̇_m1", "q̇_m2"), ("ż_s1", "ż_s2")), "velocities")
    axes[3].set_xlabel("t [s]")
    fig.suptitle(title)
    fig.tight_layout()
    evolution = out_dir / "evolution.png"
    fig.savefig(evolution, dpi=90)
    plt.close(fig)

    made = [evolution]
    if "W_m_norm" in traj and "W_s_norm" in traj:
        made.append(_weights(traj, out_dir, title))
    fig, ax = plt.subplots(figsize=(6, 6))
    ax.plot(traj["pose"][:, 0], traj["pose"][:, 1], lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"{title}: follower path")
    ax.grid(alpha=0.3)
    path = out_dir / "path.png"
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return made + [path]


def _weights(traj: dict[str, np.ndarray], out_dir: Path, title: str) -> Path:
    t = traj["t"]
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    axes[0].plot(t, traj["W_m_norm"], lw=0.9)
    axes[0].set_ylabel("‖Ŵ_m‖_F")
    axes[1].plot(t, traj["W_s_norm"], lw=0.9, color="C1")
    axes[1].set_ylabel("‖Ŵ_s‖_F")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    fig.suptitle(f"{title}: network weights (Figure 7)")
    fig.tight_layout()
    weights = out_dir / "weights.png"
    fig.savefig(weights, dpi=90)
    plt.close(fig)
    return weights


# GRID: Test C's figures place their axes by fixed margins (subplots_adjust), not tight_layout:
# their labels change little (cases on x, a metric's numbers on y), and tight_layout draws the
# whole figure once more to measure them, ~40 % of each figure's time (0.9 of Test C's
# 1.4 s of figures, measured).
def _spread_by_case(ax, rows: list[dict], key: str, cases: list[str], schemes: list[str], label: str) -> None:
    """One line per scheme on ax: the mean of key per case, bars from its min to its max, the
    schemes side by side (label: the legend's text, with {scheme})."""
    x = np.arange(len(cases))
    for k, scheme in enumerate(schemes):
        vals = [[r[key] for r in rows if r["case"] == c and r["scheme"] == scheme] for c in cases]
        mean = np.array([np.mean(v) for v in vals])
        lo, hi = np.array([np.min(v) for v in vals]), np.array([np.max(v) for v in vals])
        ax.errorbar(x + (k - (len(schemes) - 1) / 2) * 0.08, mean, yerr=[mean - lo, hi - mean], marker="o",
                    capsize=3, label=label.format(scheme=scheme))
    ax.set_xticks(x, cases)


def figure8(rows: list[dict], cases: list[str], schemes: list[str], out_path: Path) -> None:
    """Figure 8 A-D: mean ± spread of each RMS metric per case, one line per scheme."""
    labels = {"rms_qdot_m": "(A) RMS ‖q̇_m‖", "rms_zdot_s": "(B) RMS ‖ż_s‖",
              "rms_e_v": "(C) RMS e_v", "rms_e_w": "(D) RMS e_ω"}
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ax, key in zip(axes.flat, FIGURE8_KEYS):
        _spread_by_case(ax, rows, key, cases, schemes, "Setting {scheme}")
        ax.set_title(labels[key])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Test C: RMS over initial conditions and V seeds (bars: min-max)")
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.05, top=0.91, wspace=0.2, hspace=0.25)   # see GRID
    fig.savefig(out_path, dpi=90)
    plt.close(fig)


def link_figure(series: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]], path: Path, title: str) -> Path:
    """link.png: per direction, the imposed and the achieved delay over send time, and their histograms.
    series: direction -> (send time [s], imposed delay [s], achieved delay [s]) of the messages received."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), gridspec_kw={"width_ratios": [3, 1]})
    for row, (d, (t, imposed, achieved)) in enumerate(sorted(series.items())):
        ax, hx = axes[row]
        ax.plot(t, imposed * 1e3, lw=0.6, label="imposed")
        ax.plot(t, achieved * 1e3, lw=0.6, alpha=0.7, label="achieved")
        ax.set_ylabel(f"{d} delay [ms]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
        if len(imposed):
            bins = np.linspace(min(imposed.min(), achieved.min()) * 1e3, max(imposed.max(), achieved.max()) * 1e3 + 1e-6, 60)
            hx.hist(imposed * 1e3, bins=bins, alpha=0.6, label="imposed", orientation="horizontal")
            hx.hist(achieved * 1e3, bins=bins, alpha=0.6, label="achieved", orientation="horizontal")
        hx.set_xlabel("messages")
        hx.grid(alpha=0.3)
    axes[1][0].set_xlabel("send time [s]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def comparison(rows: list[dict], cases: list[str], schemes: list[str], out_path: Path) -> None:
    """Every COMPARISON_KEYS metric per case, one line per scheme (mean, bars min-max)."""
    labels = {"rms_qdot_m": "RMS ‖q̇_m‖", "rms_zdot_s": "RMS ‖ż_s‖", "rms_e_v": "RMS e_v", "rms_e_w": "RMS e_ω",
              "path_length_m": "path length [m]", "task_time_s": "task time [s] (95 % of the path)",
              "channel_energy_min_J": "least channel energy [J] (< 0: active)"}
    fig, axes = plt.subplots(2, 4, figsize=(18, 8))
    for ax, key in zip(axes.flat, COMPARISON_KEYS):
        _spread_by_case(ax, rows, key, cases, schemes, "{scheme}")
        if key == "channel_energy_min_J":
            ax.axhline(0.0, color="k", lw=0.6)
            ax.set_yscale("symlog", linthresh=1e-3)
        ax.set_title(labels[key])
        ax.grid(alpha=0.3)
    axes.flat[-1].axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.suptitle("Schemes over the Test C cases: mean over initial conditions and seeds (bars: min-max)")
    fig.subplots_adjust(left=0.04, right=0.99, bottom=0.05, top=0.9, wspace=0.22, hspace=0.3)   # see GRID
    fig.savefig(out_path, dpi=90)
    plt.close(fig)
