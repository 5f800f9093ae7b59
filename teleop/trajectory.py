"""The per-tick records of both sites and their named arrays (what trajectory.npz holds).

Each site records one row per exchange tick, at the tick's start: its state, its logged signals
(the site's LOG_FIELDS) and its link columns (LINK_FIELDS). The in-process runner and the networked sites write the same rows.
"""

import numpy as np

from follower_site import site as follower_site
from leader_site import site as leader_site

# Link columns of a site (k = its inbound direction): the imposed delay d_k, the age of the newest
# sample held, the monitor's state (teleop/supervision.py: 0 ok, 1 bridging, 2 safe_stop,
# 3 recovering), the remote signal the controller used (the held sample, or the estimate or the
# stop reference), and the sequence number of the newest message due (lost or not; NaN where
# the site cannot know it, i.e. in real time, where lost messages leave no notice).
LINK_FIELDS = {k: ((f"d{k}", 1), (f"age{k}", 1), (f"link{k}", 1), (f"used{k}", 4), (f"due{k}", 1)) for k in (1, 2)}
LINK_WIDTH = 8
LEADER_COLUMNS = (("q_m", 2), ("qdot_m", 2)) + leader_site.LOG_FIELDS + LINK_FIELDS[1]
FOLLOWER_COLUMNS = (("pose", 3), ("v_s", 2), ("v_y", 1), ("z_s", 2)) + follower_site.LOG_FIELDS + LINK_FIELDS[2]
LEADER_WIDTH = sum(w for _, w in LEADER_COLUMNS)
FOLLOWER_WIDTH = sum(w for _, w in FOLLOWER_COLUMNS)


def split(rows: np.ndarray, columns) -> dict[str, np.ndarray]:
    """Named views of a (n, width) record; width-1 columns become 1-D."""
    out, i = {}, 0
    for name, width in columns:
        out[name] = rows[:, i] if width == 1 else rows[:, i:i + width]
        i += width
    return out


def assemble(t: np.ndarray, leader_rows: np.ndarray, follower_rows: np.ndarray) -> dict[str, np.ndarray]:
    """Both sites' records aligned on simulation time t (s)."""
    traj = {"t": t}
    traj.update(split(leader_rows, LEADER_COLUMNS))
    traj.update(split(follower_rows, FOLLOWER_COLUMNS))
    return traj
