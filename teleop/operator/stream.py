"""The operator stream of a run: one row per leader tick of a live source, in Parquet.

| column      | type          | unit | meaning                                                  |
|-------------|---------------|------|----------------------------------------------------------|
| t_s         | float64       | s    | the tick's time (the leader's clock)                     |
| input_t_s   | float64       | s    | input time of the newest sample (NaN: none yet)          |
| axes        | list<float64> | -    | that sample's axes, each in [−1, 1]                      |
| buttons     | list<bool>    | -    | its buttons                                              |
| enable      | bool          | -    | its enable (dead-man) held                               |
| engaged     | bool          | -    | the safety rules let it drive (teleop/operator/safety.py)|
| reason      | string        | -    | why (safety.REASONS)                                     |
| q_d1, q_d2  | float64       | rad  | the intended device position applied over the tick       |
| tau_h1, tau_h2 | float64    | N m  | the arm's torque at the tick's start                     |
| latency_ms  | float64       | ms   | input latency: from the input's reading (the page's event, the device's report) to this tick, which took it; NaN at a tick that took no new input |

`replay_rows` turns a stream back into the leader's q_d rows (leader_site/site.py): the same
q_d over the same ticks, so the same hands drive a run with another scheme or link. Past the
stream's end q_d is neutral (the hands let go).
"""

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from teleop.operator import OperatorError
from teleop.operator.safety import Hands

FILE_NAME = "operator.parquet"
BLOCK = 1000    # ticks handed to the writer's sink at a time
SCHEMA = pa.schema([
    ("t_s", pa.float64()), ("input_t_s", pa.float64()), ("axes", pa.list_(pa.float64())),
    ("buttons", pa.list_(pa.bool_())), ("enable", pa.bool_()), ("engaged", pa.bool_()), ("reason", pa.string()),
    ("q_d1", pa.float64()), ("q_d2", pa.float64()), ("tau_h1", pa.float64()), ("tau_h2", pa.float64()),
    ("latency_ms", pa.float64()),
])


class StreamWriter:
    """Collects the ticks of a run in memory (10⁵ ticks: a few MB) and writes them on close.
    sink(rows, start, stop), if set, is handed each BLOCK of ticks once added, and the rest at
    close: the columns (lists that only grow) and the range (the run's recording, which converts
    them later, at a tick of its own: teleop/recording/sitelog.py)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: dict[str, list] = {name: [] for name in SCHEMA.names}
        self.sink = None

    def add(self, t_s: float, hands: Hands, q_d, tau_h, latency_ms: float = np.nan) -> None:
        s, r = hands.sample, self.rows
        r["t_s"].append(t_s)
        r["input_t_s"].append(np.nan if s is None else s.t_s)
        r["axes"].append([] if s is None else list(s.axes))
        r["buttons"].append([] if s is None else list(s.buttons))
        r["enable"].append(False if s is None else s.enable)
        r["engaged"].append(hands.engaged)
        r["reason"].append(hands.reason)
        r["q_d1"].append(q_d[0])
        r["q_d2"].append(q_d[1])
        r["tau_h1"].append(tau_h[0])
        r["tau_h2"].append(tau_h[1])
        r["latency_ms"].append(latency_ms)
        n = len(r["t_s"])
        if self.sink is not None and n % BLOCK == 0:
            self.sink(r, n - BLOCK, n)

    def close(self) -> None:
        n = len(self.rows["t_s"])
        if self.sink is not None and n % BLOCK:
            self.sink(self.rows, n - n % BLOCK, n)
        pq.write_table(pa.table(self.rows, schema=SCHEMA), self.path)


def find(where: str | Path) -> Path:
    """The stream file of `where`: the file itself, or FILE_NAME in the run directory or in its
    leader's directory. OperatorError naming the path if there is none."""
    where = Path(where)
    for path in (where, where / FILE_NAME, where / "leader" / FILE_NAME):
        if path.is_file():
            return path
    raise OperatorError(f"replay:{where}: no operator stream there (looked for {FILE_NAME} in it and in its leader/)")


def read(path: Path) -> pa.Table:
    try:
        table = pq.read_table(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise OperatorError(f"{path}: not an operator stream ({exc})") from None
    missing = [name for name in ("t_s", "q_d1", "q_d2") if name not in table.column_names]
    if missing:
        raise OperatorError(f"{path}: not an operator stream (no column {missing[0]})")
    return table


def replay_rows(path: Path, period_s: float, h: float) -> np.ndarray:
    """(n, 4) rows [t_k − h/2, t_k + period − h/2, q_d1, q_d2], one per recorded tick t_k: each
    holds every fine step of its tick (t_k + i h, i < n_sub) and none of the next."""
    table = read(path)
    t = table.column("t_s").to_numpy()
    if t.size and not np.all(np.diff(t) > 0):
        raise OperatorError(f"{path}: the ticks' times t_s are not increasing")
    rows = np.empty((t.size, 4))
    rows[:, 0] = t - h / 2
    rows[:, 1] = t + period_s - h / 2
    rows[:, 2] = table.column("q_d1").to_numpy()
    rows[:, 3] = table.column("q_d2").to_numpy()
    return rows
