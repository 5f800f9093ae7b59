"""Run metrics: the Figure 8 RMS values (SPEC §5) and the path travelled.

    rms_qdot_m = RMS ‖q̇_m‖,  rms_zdot_s = RMS ‖ż_s‖,
    e = k_g q_m(t) − z_s(t) (undelayed): rms_e_v, rms_e_w the RMS of its two components.
"""

import numpy as np


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def figure8(traj: dict[str, np.ndarray], k_g: float) -> dict[str, float]:
    e = k_g * traj["q_m"] - traj["z_s"]
    xy = traj["pose"][:, :2]
    return {
        "rms_qdot_m": _rms(np.linalg.norm(traj["qdot_m"], axis=1)),
        "rms_zdot_s": _rms(np.linalg.norm(traj["zdot_s"], axis=1)),
        "rms_e_v": _rms(e[:, 0]),
        "rms_e_w": _rms(e[:, 1]),
        "path_length_m": float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1))),
        "final_distance_m": float(np.linalg.norm(xy[-1] - xy[0])),
    }


FIGURE8_KEYS = ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w")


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
    from teleop.supervision import BRIDGING, SAFE_STOP, STATES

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
