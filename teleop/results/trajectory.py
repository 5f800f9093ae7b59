"""The per-tick records of both sites and their named arrays (what trajectory.npz holds).

Each site records one row per exchange tick, at the tick's start: its state, its logged signals
(the site's LOG_FIELDS, then its control law's: the scheme's SiteLaw.signals) and its link
columns (LINK_FIELDS) and the channel energy it observes (CHANNEL_FIELDS). The in-process runner and the networked sites write the same rows; their
layout depends on the scheme: `columns(scheme, site)`.
"""

import numpy as np

from follower_site import site as follower_site
from leader_site import site as leader_site

# Link columns of a site (k = its inbound direction): the imposed delay d_k, the age of the newest
# sample held, the monitor's state (teleop/link/supervision.py: 0 ok, 1 bridging, 2 safe_stop,
# 3 recovering), the remote signal the controller used (the held sample, or the estimate or the
# stop reference), and the sequence number of the newest message due (lost or not; NaN where
# the site cannot know it, i.e. in real time, where lost messages leave no notice).
LINK_FIELDS = {k: ((f"d{k}", 1), (f"age{k}", 1), (f"link{k}", 1), (f"used{k}", 4), (f"due{k}", 1)) for k in (1, 2)}
LINK_WIDTH = 8
# Then the channel energy observed at the site at the tick's start [J] (teleop/link/exchange.py).
CHANNEL_FIELDS = {k: ((f"E_obs{k}", 1),) for k in (1, 2)}
STATE_COLUMNS = {"leader": (("q_m", 2), ("qdot_m", 2)),
                 "follower": (("pose", 3), ("v_s", 2), ("v_y", 1), ("z_s", 2))}


def columns(scheme, site: str) -> tuple[tuple[str, int], ...]:
    """(name, width) of a site's row under a scheme (teleop.schemes.Scheme), in order."""
    if site == "leader":
        return STATE_COLUMNS[site] + leader_site.LOG_FIELDS + scheme.leader.signals + LINK_FIELDS[1] + CHANNEL_FIELDS[1]
    return (STATE_COLUMNS[site] + follower_site.LOG_FIELDS + scheme.follower.signals + LINK_FIELDS[2]
            + CHANNEL_FIELDS[2])


def width(scheme, site: str) -> int:
    return sum(w for _, w in columns(scheme, site))


def records(n: int, width: int) -> np.ndarray:
    """Room for n rows of a site's record, column-major, so that:
    - each named array of the trajectory is contiguous, and the metrics read a column without
      striding over every row (the whole of simulate() 10 % faster);
    - a row (the exchange's `row`: `records(n, w)[j]`) is the same kind of array, a strided view,
      in the in-process run and in a networked site, so one compiled exchange serves both
      (teleop/link/exchange.py). The exchange writes a row in either order at the same speed.
    n ≥ 2: numpy calls a record of one row C-contiguous as well, and Numba types it so."""
    return np.empty((n, width), order="F")


def split(rows: np.ndarray, columns) -> dict[str, np.ndarray]:
    """Named views of a (n, width) record, or of one row (width,); a width-1 column loses its
    last axis (1-D of a record; of a row, a 0-d view)."""
    out, i = {}, 0
    for name, width in columns:
        block = rows[..., i:i + width]
        out[name] = block[..., 0] if width == 1 else block
        i += width
    return out


def assemble(scheme, t: np.ndarray, leader_rows: np.ndarray, follower_rows: np.ndarray) -> dict[str, np.ndarray]:
    """Both sites' records aligned on simulation time t (s)."""
    traj = {"t": t}
    traj.update(split(leader_rows, columns(scheme, "leader")))
    traj.update(split(follower_rows, columns(scheme, "follower")))
    return traj
