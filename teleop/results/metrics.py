"""Run metrics: the Figure 8 RMS values (SPEC §5), the path travelled and the channel energy.

    rms_qdot_m = RMS ‖q̇_m‖,  rms_zdot_s = RMS ‖ż_s‖,
    e = k_g q_m(t) − z_s(t) (undelayed): rms_e_v, rms_e_w the RMS of its two components.
    path_length_m: the follower's path; task_time_s: when it has covered 95 % of it (how soon the
    operator's task is done: the inputs end at 64 s, a sluggish or drifting loop finishes later).
    channel energy E(t) = ∫ f_ch_m · k_g q_m dt − ∫ f_ch_s · v_ch_s dt: what entered the delayed
    channel at the leader's port less what left it at the follower's (teleop/link/exchange.py);
    its minimum < 0 means the channel generated energy (the link made the loop active).
"""

import numpy as np

from teleop.link.supervision import BRIDGING, SAFE_STOP, STATES


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def figure8(traj: dict[str, np.ndarray], k_g: float) -> dict[str, float]:
    e = k_g * traj["q_m"] - traj["z_s"]
    xy = traj["pose"][:, :2]
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    travelled = np.concatenate([[0.0], np.cumsum(step)])
    done = np.flatnonzero(travelled >= TASK_SHARE * travelled[-1])
    return {
        "rms_qdot_m": _rms(np.linalg.norm(traj["qdot_m"], axis=1)),
        "rms_zdot_s": _rms(np.linalg.norm(traj["zdot_s"], axis=1)),
        "rms_e_v": _rms(e[:, 0]),
        "rms_e_w": _rms(e[:, 1]),
        "path_length_m": float(np.sum(step)),
        "task_time_s": float(traj["t"][done[0]]) if travelled[-1] > 0 else 0.0,
        "final_distance_m": float(np.linalg.norm(xy[-1] - xy[0])),
    }


FIGURE8_KEYS = ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w")
TASK_SHARE = 0.95
# The comparison of schemes (docs/schemes.md): Figure 8's four, the path, the task time, and the
# least channel energy (< 0: the link made the loop active).
COMPARISON_KEYS = FIGURE8_KEYS + ("path_length_m", "task_time_s", "channel_energy_min_J")


# Per site: its inbound direction k and the sender's signal it receives, [position, rate] columns.
SUPERVISED = {"leader": (1, "z_s", "zdot_s"), "follower": (2, "q_m", "qdot_m")}


def _runs(mask: np.ndarray) -> tuple[int, int]:
    """(number of runs of True, longest run) in a boolean series."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return len(starts), int(np.max(ends - starts)) if len(starts) else 0


def supervision_metrics(traj: dict[str, np.ndarray], period_s: float, truth_known: bool) -> dict:
    """metrics.json["supervision"]: per site, time in each link state, safe stops, the longest
    bridge and, where the truth is known (in-process, lockstep), the RMS error of the bridged
    remote signal against what a lossless link would have delivered (`bridge_rmse`, position
    part; `_rate` for the rate part) next to that of holding the last sample (`hold_rmse`)."""

    out = {}
    for site, (k, pos, rate) in SUPERVISED.items():
        state = traj[f"link{k}"].astype(np.int64)
        sent = np.concatenate([traj[pos], traj[rate]], axis=1)
        bridging = state == BRIDGING
        stops, _ = _runs(state == SAFE_STOP)
        _, longest = _runs(bridging)
        m = {"time_in_state_s": {name: float(np.sum(state == i) * period_s) for i, name in enumerate(STATES)},
             "safe_stops": stops, "longest_bridge_s": longest * period_s}
        due, age = traj[f"due{k}"], traj[f"age{k}"]
        rows = np.flatnonzero(bridging & np.isfinite(due) & (due >= 0) & np.isfinite(age))
        if truth_known and len(rows):
            truth = sent[due[rows].astype(np.int64)]
            held = sent[rows - np.rint(age[rows] / period_s).astype(np.int64)]
            used = traj[f"used{k}"][rows]
            for name, est in (("bridge", used), ("hold", held)):
                m[f"{name}_rmse"] = _rms(np.linalg.norm(est[:, :2] - truth[:, :2], axis=1))
                m[f"{name}_rmse_rate"] = _rms(np.linalg.norm(est[:, 2:] - truth[:, 2:], axis=1))
        else:
            m.update(bridge_rmse=None, hold_rmse=None, bridge_rmse_rate=None, hold_rmse_rate=None)
        out[site] = m
    return out


STOPPING_KEYS = ("stop_distance_m", "stop_time_s")   # stopping's


def stopping(traj: dict[str, np.ndarray], period_s: float) -> dict[str, float]:
    """The follower's safe stops: stop_time_s, the time its link supervisor spent in safe stop, and
    stop_distance_m, the path the robot travelled meanwhile (from the stop's start, braking, to
    standing still or the link's return). Zero for a run without a safe stop."""
    k = SUPERVISED["follower"][0]
    stopped = traj[f"link{k}"].astype(np.int64) == SAFE_STOP
    step = np.linalg.norm(np.diff(traj["pose"][:, :2], axis=0), axis=1)   # travelled from sample i to i + 1
    return {"stop_time_s": float(np.sum(stopped) * period_s), "stop_distance_m": float(np.sum(step[stopped[:-1]]))}


def channel_energy(traj: dict[str, np.ndarray], k_g: float, period_s: float) -> np.ndarray:
    """E(t_j) [J] at each tick's start, from both sites' port signals (the whole channel, as
    neither site alone sees it): the sum over earlier ticks of (P_in at the leader − P_out at the
    follower)·period."""
    p_in = np.sum(traj["f_ch_m"] * (k_g * traj["q_m"]), axis=1)
    p_out = np.sum(traj["f_ch_s"] * traj["v_ch_s"], axis=1)
    return np.concatenate([[0.0], np.cumsum((p_in - p_out) * period_s)[:-1]])


def channel_metrics(traj: dict[str, np.ndarray], k_g: float, period_s: float) -> dict[str, float]:
    """metrics.json: the minimum of the channel energy E(t), and of each site's observed W
    (E_obs1 at the leader, E_obs2 at the follower: what its passivity observer saw)."""
    energy = channel_energy(traj, k_g, period_s)
    return {"channel_energy_min_J": float(np.min(energy)), "channel_energy_final_J": float(energy[-1]),
            "observed_energy_min_J": {"leader": float(np.min(traj["E_obs1"])),
                                      "follower": float(np.min(traj["E_obs2"]))}}
