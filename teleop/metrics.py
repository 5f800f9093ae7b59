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
