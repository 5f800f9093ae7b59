"""How much of a networked run is kept: the record level (`--record`, docs/recording.md).

| level     | what the run directory keeps                                                          |
|-----------|----------------------------------------------------------------------------------------|
| `full`    | every signal at every tick: trajectory.npz, the Rerun recording, the proxy's message  |
|           | log, the sites' arrivals and timing, the figures, metrics.json, events (the default)  |
| `control` | CONTROL_SIGNALS every CONTROL_HZ in trajectory.npz, the recording at CONTROL_HZ, the  |
|           | figures, metrics.json, events                                                         |
| `summary` | metrics.json, the sites' events.jsonl, the proxy's epochs.jsonl and clock.json, and  |
|           | every process's meta.json only                                                         |

Every level computes the same metrics from every tick: the sites write their rows at the run's
rate whatever the level, and the assembly reads them (teleop/results/rowfiles.py) before it
removes them.
"""

from teleop.errors import UserError

LEVELS = ("full", "control", "summary")
CONTROL_HZ = 100.0
# What drives and shows the loop: both states and the remote signals each controller used, the
# control actions and the operator's and environment's forces (the contact's too), the paper's r
# (or e) and the networks' weights, and the link (imposed delay, monitor state) in each direction.
CONTROL_SIGNALS = ("q_m", "qdot_m", "tau_m", "tau_h", "e_m", "r_m", "W_m_norm", "d1", "link1", "used1",
                   "pose", "v_s", "z_s", "zdot_s", "u_s", "f_e", "f_ey", "f_n", "n_c", "e_s", "r_s", "W_s_norm",
                   "d2", "link2", "used2")


class RecordError(UserError):
    """An unknown record level."""


def level(name: str) -> str:
    if name not in LEVELS:
        raise RecordError(f"--record {name!r}: not a record level (full, control or summary)")
    return name


def stride(name: str, period_ns: int) -> int:
    """Every how many ticks the level keeps a row of the recording and of trajectory.npz."""
    return max(1, round(1e9 / (CONTROL_HZ * period_ns))) if name == "control" else 1


def signals(name: str, names) -> tuple[str, ...]:
    """The arrays of trajectory.npz at the level, of a run whose arrays are `names` (t first)."""
    if name == "full":
        return tuple(names)
    if name == "control":
        return ("t",) + tuple(n for n in names if n in CONTROL_SIGNALS)
    return ()


def add_record_args(p) -> None:
    p.add_argument("--record", type=str, default="full", metavar="full|control|summary",
                   help="how much of the run is kept: every signal at every tick (full, the default), the control "
                        f"signals at {CONTROL_HZ:g} Hz (control), or the metrics and events only (summary)")
