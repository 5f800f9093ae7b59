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

import queue
import sys
import threading
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from teleop.operator import OperatorError
from teleop.operator.safety import Hands

FILE_NAME = "operator.parquet"
BLOCK = 1000            # ticks handed over at a time: to the sink, then to the file's writer
GROUP_BLOCKS = 10       # blocks per Parquet row group (10 s of ticks at 1 kHz)
QUEUE_BLOCKS = 30       # blocks waiting for the writer at most (30 s); past that a block is refused, counted
REFUSED_KEY = b"teleop.refused_ticks"   # the file's key-value metadata: ticks the full queue refused
SCHEMA = pa.schema([
    ("t_s", pa.float64()), ("input_t_s", pa.float64()), ("axes", pa.list_(pa.float64())),
    ("buttons", pa.list_(pa.bool_())), ("enable", pa.bool_()), ("engaged", pa.bool_()), ("reason", pa.string()),
    ("q_d1", pa.float64()), ("q_d2", pa.float64()), ("tau_h1", pa.float64()), ("tau_h2", pa.float64()),
    ("latency_ms", pa.float64()),
])


def _empty() -> dict[str, list]:
    return {name: [] for name in SCHEMA.names}


class StreamWriter:
    """Writes the ticks of a run to path as they come, in bounded memory whatever the run's length:
    the ticks of the current BLOCK are kept as columns (`block`, ticks `first`.. of the run); a
    full block goes to sink(block, first), if set (the run's recording: teleop/recording/sitelog.py,
    which converts it later, at a tick of its own), then to a thread that appends it to the file, a
    row group every GROUP_BLOCKS. The file is written beside path and moved there at close: a path
    holds a whole stream or nothing. A block the writer's queue (QUEUE_BLOCKS) cannot take is
    refused, counted in `refused` and in the file's metadata (REFUSED_KEY), and said at close."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.partial = self.path.with_name(f".{self.path.name}.partial")
        self.block, self.first, self.n, self.refused = _empty(), 0, 0, 0
        self.sink = None
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_BLOCKS)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._write, name="operator-stream", daemon=True)
        self._thread.start()

    def add(self, t_s: float, hands: Hands, q_d, tau_h, latency_ms: float = np.nan) -> None:
        s, r = hands.sample, self.block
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
        self.n += 1
        if self.n - self.first == BLOCK:
            self._hand_over()

    def _hand_over(self) -> None:
        """The current block to the sink and the writer; a new block begins (the old one is never
        touched again: the sink reads it later)."""
        block, first = self.block, self.first
        self.block, self.first = _empty(), self.n
        if not block["t_s"]:
            return
        if self.sink is not None:
            self.sink(block, first)
        try:
            self._queue.put_nowait(block)
        except queue.Full:
            self.refused += len(block["t_s"])

    def _write(self) -> None:
        """The writer's thread: blocks from the queue into row groups of the partial file, until None."""
        writer, group = None, []
        try:
            while True:
                block = self._queue.get()
                if block is not None:
                    group.append(pa.table(block, schema=SCHEMA))
                if group and (block is None or len(group) == GROUP_BLOCKS):
                    if writer is None:
                        writer = pq.ParquetWriter(self.partial, SCHEMA)
                    writer.write_table(pa.concat_tables(group))
                    group = []
                if block is None:
                    break
            if writer is None:
                writer = pq.ParquetWriter(self.partial, SCHEMA)
            writer.add_key_value_metadata({REFUSED_KEY: str(self.refused).encode()})
        except BaseException as exc:   # said at close, in the leader's thread
            self._error = exc
        finally:
            if writer is not None:
                writer.close()

    def close(self) -> None:
        """The rest handed over, the file finished and moved to path (what the writer met, raised
        here, if it could not be written)."""
        self._hand_over()
        while self._thread.is_alive():   # a writer that failed takes nothing more
            try:
                self._queue.put(None, timeout=0.1)
                break
            except queue.Full:
                continue
        self._thread.join()
        if self._error is not None:
            self.partial.unlink(missing_ok=True)
            raise self._error
        self.partial.replace(self.path)
        if self.refused:
            sys.stderr.write(f"operator stream: {self.refused} ticks refused (the writer fell behind), "
                             f"{self.path} lacks them\n")


def find(where: str | Path) -> Path:
    """The stream file of `where`: the file itself, or FILE_NAME in the run directory or in its
    leader's directory. OperatorError naming the path if there is none."""
    where = Path(where)
    for path in (where, where / FILE_NAME, where / "leader" / FILE_NAME):
        if path.is_file():
            return path
    raise OperatorError(f"replay:{where}: no operator stream there (looked for {FILE_NAME} in it and in its leader/)")


def _open(path: Path) -> pq.ParquetFile:
    """The stream file, its columns t_s, q_d1 and q_d2 there (OperatorError naming the path if not)."""
    try:
        pf = pq.ParquetFile(path)
    except (OSError, pa.ArrowInvalid) as exc:
        raise OperatorError(f"{path}: not an operator stream ({exc})") from None
    missing = [name for name in ("t_s", "q_d1", "q_d2") if name not in pf.schema_arrow.names]
    if missing:
        raise OperatorError(f"{path}: not an operator stream (no column {missing[0]})")
    return pf


def read(path: Path) -> pa.Table:
    try:
        return _open(path).read()
    except (OSError, pa.ArrowInvalid) as exc:
        raise OperatorError(f"{path}: not an operator stream ({exc})") from None


def read_report(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """(latency_ms, engaged, refused ticks) of a stream: the two columns alone (an hour's stream
    is 3.6 million rows), empty where a stream lacks one."""
    pf = _open(path)
    names = [n for n in ("latency_ms", "engaged") if n in pf.schema_arrow.names]
    table = pf.read(columns=names)
    latency = table.column("latency_ms").to_numpy() if "latency_ms" in names else np.empty(0)
    engaged = table.column("engaged").to_numpy(zero_copy_only=False) if "engaged" in names else np.empty(0)
    return latency, engaged, int((pf.metadata.metadata or {}).get(REFUSED_KEY, b"0"))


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
