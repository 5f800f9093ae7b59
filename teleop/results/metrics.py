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


# The metrics read a run's trajectory in chunks of CHUNK_ROWS ticks, whether it is in memory (the
# in-process run) or in the sites' row files (a networked run, teleop/results/rowfiles.py): the
# same bounds in both, so the same sums in the same order, the same numbers bit for bit, and a
# networked run's assembly holds one chunk at a time whatever its length. A run of at most
# CHUNK_ROWS ticks gives the numbers of one sum over the whole run.
CHUNK_ROWS = 1 << 16


class InMemory:
    """A trajectory in memory (name -> array, one row per tick) as a chunk source: n ticks;
    read(a, b, names), the rows a..b-1 of those arrays; take(name, idx), the rows idx."""

    def __init__(self, traj: dict[str, np.ndarray]):
        self.traj, self.n = traj, len(traj["t"])

    def read(self, a: int, b: int, names) -> dict[str, np.ndarray]:
        return {name: self.traj[name][a:b] for name in names}

    def take(self, name: str, idx: np.ndarray) -> np.ndarray:
        return self.traj[name][idx]


def source(traj):
    """A chunk source: a trajectory dict in memory, or anything with n, read and take."""
    return InMemory(traj) if isinstance(traj, dict) else traj


def chunks(src, names):
    """(first row, the arrays `names` of rows first..first+CHUNK_ROWS-1) over the run."""
    for a in range(0, src.n, CHUNK_ROWS):
        yield a, src.read(a, min(src.n, a + CHUNK_ROWS), names)


def _sumsq(x: np.ndarray) -> float:
    return float(np.sum(np.square(x)))


def _rms_of(sumsq: float, n: int) -> float:
    return float(np.sqrt(sumsq / n))


def _steps(xy: np.ndarray, prev: np.ndarray | None) -> np.ndarray:
    """The path's steps into each row of xy (from the row before it, the previous chunk's last for the first)."""
    return np.linalg.norm(np.diff(xy if prev is None else np.concatenate([prev, xy]), axis=0), axis=1)


def figure8(traj, k_g: float) -> dict[str, float]:
    src = source(traj)
    sums = dict.fromkeys(("qdot", "zdot", "ev", "ew", "path"), 0.0)
    travelled, prev, first = 0.0, None, None
    for _, c in chunks(src, ("q_m", "z_s", "qdot_m", "zdot_s", "pose")):
        e = k_g * c["q_m"] - c["z_s"]
        xy = c["pose"][:, :2]
        step = _steps(xy, prev)
        sums["qdot"] += _sumsq(np.linalg.norm(c["qdot_m"], axis=1))
        sums["zdot"] += _sumsq(np.linalg.norm(c["zdot_s"], axis=1))
        sums["ev"] += _sumsq(e[:, 0])
        sums["ew"] += _sumsq(e[:, 1])
        sums["path"] += float(np.sum(step))
        travelled = float(np.cumsum(np.concatenate([[travelled], step]))[-1])   # in tick order, as task_time reads it
        first = xy[0].copy() if first is None else first
        prev = xy[-1:].copy()
    n = src.n
    return {
        "rms_qdot_m": _rms_of(sums["qdot"], n),
        "rms_zdot_s": _rms_of(sums["zdot"], n),
        "rms_e_v": _rms_of(sums["ev"], n),
        "rms_e_w": _rms_of(sums["ew"], n),
        "path_length_m": sums["path"],
        "task_time_s": _task_time(src, TASK_SHARE * travelled) if travelled > 0 else 0.0,
        "final_distance_m": float(np.linalg.norm(prev[0] - first)),
    }


def _task_time(src, share_m: float) -> float:
    """When the path travelled first reaches share_m [m] (a second pass over the poses)."""
    travelled, prev = 0.0, None
    for _, c in chunks(src, ("t", "pose")):
        xy = c["pose"][:, :2]
        along = np.cumsum(np.concatenate([[travelled], _steps(xy, prev)]))   # from the row before the chunk's
        along = along if prev is None else along[1:]                          # (the run's first row: 0)
        done = np.flatnonzero(along >= share_m)
        if done.size:
            return float(c["t"][done[0]])
        travelled, prev = float(along[-1]), xy[-1:].copy()
    return float(src.read(src.n - 1, src.n, ("t",))["t"][0])


FIGURE8_KEYS = ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w")
TASK_SHARE = 0.95
# The comparison of schemes (docs/schemes.md): Figure 8's four, the path, the task time, and the
# least channel energy (< 0: the link made the loop active).
COMPARISON_KEYS = FIGURE8_KEYS + ("path_length_m", "task_time_s", "channel_energy_min_J")


# Per site: its inbound direction k and the sender's signal it receives, [position, rate] columns.
SUPERVISED = {"leader": (1, "z_s", "zdot_s"), "follower": (2, "q_m", "qdot_m")}


class _Runs:
    """The runs of True in a boolean series fed chunk by chunk: how many, and the longest."""

    def __init__(self):
        self.count = self.longest = self.open = 0   # open: the run the last chunk ended in

    def feed(self, mask: np.ndarray) -> None:
        edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
        starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
        lengths = ends - starts
        if lengths.size and starts[0] == 0 and self.open:
            lengths[0] += self.open   # the run the previous chunk ended in goes on
            self.count -= 1
        self.count += lengths.size
        self.longest = max(self.longest, self.open, int(np.max(lengths)) if lengths.size else 0)
        self.open = int(lengths[-1]) if lengths.size and ends[-1] == mask.size else 0


def supervision_metrics(traj, period_s: float, truth_known: bool) -> dict:
    """metrics.json["supervision"]: per site, time in each link state, safe stops, the longest
    bridge and, where the truth is known (in-process, lockstep), the RMS error of the bridged
    remote signal against what a lossless link would have delivered (`bridge_rmse`, position
    part; `_rate` for the rate part) next to that of holding the last sample (`hold_rmse`)."""

    src = source(traj)
    out = {}
    for site, (k, pos, rate) in SUPERVISED.items():
        in_state = np.zeros(len(STATES), dtype=np.int64)
        stops, bridges = _Runs(), _Runs()
        sums = dict.fromkeys(("bridge", "hold", "bridge_rate", "hold_rate"), 0.0)
        n_bridged = 0
        for a, c in chunks(src, (f"link{k}", f"due{k}", f"age{k}", f"used{k}")):
            state = c[f"link{k}"].astype(np.int64)
            in_state += [np.sum(state == i) for i in range(len(STATES))]
            bridging = state == BRIDGING
            stops.feed(state == SAFE_STOP)
            bridges.feed(bridging)
            due, age = c[f"due{k}"], c[f"age{k}"]
            rows = np.flatnonzero(bridging & np.isfinite(due) & (due >= 0) & np.isfinite(age))
            if not (truth_known and len(rows)):
                continue
            def sent(idx):
                return np.concatenate([src.take(pos, idx), src.take(rate, idx)], axis=1)
            truth = sent(due[rows].astype(np.int64))
            held = sent(a + rows - np.rint(age[rows] / period_s).astype(np.int64))
            used = c[f"used{k}"][rows]
            for name, est in (("bridge", used), ("hold", held)):
                sums[name] += _sumsq(np.linalg.norm(est[:, :2] - truth[:, :2], axis=1))
                sums[f"{name}_rate"] += _sumsq(np.linalg.norm(est[:, 2:] - truth[:, 2:], axis=1))
            n_bridged += len(rows)
        m = {"time_in_state_s": {name: float(in_state[i] * period_s) for i, name in enumerate(STATES)},
             "safe_stops": stops.count, "longest_bridge_s": bridges.longest * period_s}
        if n_bridged:
            for name in ("bridge", "hold"):
                m[f"{name}_rmse"] = _rms_of(sums[name], n_bridged)
                m[f"{name}_rmse_rate"] = _rms_of(sums[f"{name}_rate"], n_bridged)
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


def channel_metrics(traj, k_g: float, period_s: float) -> dict[str, float]:
    """metrics.json: the minimum of the channel energy E(t) (channel_energy's, summed chunk by
    chunk in the same order), and of each site's observed W (E_obs1 at the leader, E_obs2 at the
    follower: what its passivity observer saw)."""
    src = source(traj)
    energy, least, final = 0.0, np.inf, 0.0
    observed = {"leader": np.inf, "follower": np.inf}
    for _, c in chunks(src, ("f_ch_m", "q_m", "f_ch_s", "v_ch_s", "E_obs1", "E_obs2")):
        p_in = np.sum(c["f_ch_m"] * (k_g * c["q_m"]), axis=1)
        p_out = np.sum(c["f_ch_s"] * c["v_ch_s"], axis=1)
        e = np.cumsum(np.concatenate([[energy], (p_in - p_out) * period_s]))   # E at the chunk's ticks, then after
        least, final, energy = min(least, float(np.min(e[:-1]))), float(e[-2]), float(e[-1])
        observed = {"leader": min(observed["leader"], float(np.min(c["E_obs1"]))),
                    "follower": min(observed["follower"], float(np.min(c["E_obs2"])))}
    return {"channel_energy_min_J": least, "channel_energy_final_J": final, "observed_energy_min_J": observed}
