"""The proxy's message log: one line per message (and per copy) of a run, as the proxy wrote it
(DIR/netem/messages.csv; a restarted proxy: messages.1.csv, ...), and the same rows as one
Parquet table (DIR/netem/messages.parquet), the form `teleop launch` and `teleop assemble` keep.

The proxy writes CSV: a line costs it a formatted string, and the file is whole up to its last
line if the proxy is killed. Once the run is assembled, `teleop launch` (or `teleop assemble`,
the Compose deployment's report) converts the parts into
one Parquet table (zstd, columnar, typed: about a fifth of the CSV; its rows by part, direction
and sequence) and removes them. Reading it:

    import pyarrow.compute as pc
    import pyarrow.parquet as pq
    log = pq.read_table("runs/demo/netem/messages.parquet")   # one row per message (and copy)
    d2 = log.filter(pc.equal(log["direction"], "d2"))
    imposed_ms = pc.subtract(d2["release_ns"], d2["send_t_ns"]).to_numpy() * 1e-6

(the reader docs/networked.md shows, and tests/netem/test_messagelog.py runs).
The columns are COLUMNS (their types: TYPES), and `part`: 0 for messages.csv, k for
messages.k.csv (the proxy's k-th restart). `forward_wall_ns` is null for a message not forwarded.
The wall-clock columns are on run clocks (teleop/net/clock.py: the wall clock at the start, then
monotonic): `send_wall_ns` the sender's, the others the proxy's, and `release_wall_ns` is the
run's start + `release_ns`. In real time, `recv_wall_ns` is when the proxy took the message (at
its next wake-up, at most a period after it arrived: netem/serve.py). In lockstep, where states travel in batches
(teleop/net/wire.py), the wall clocks are the batch's: `recv_wall_ns` when the batch arrived,
`forward_wall_ns` when the message was added to the batch going on (a runtime `teleop netem set`
applies from the first batch that arrives after it). In virtual time nothing reads them: the
run's delays are its release times.

The conversion runs in a child process (`python -m netem.messagelog DIR`) that leaves with
os._exit once the table is closed and in place: Arrow's thread pools, torn down at an ordinary
interpreter exit, can abort the process then (apache/arrow#34314; seen once in ten runs when the
proxy wrote Parquet itself), and a run must not pay for that.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

COLUMNS = ("direction", "seq", "send_t_ns", "send_wall_ns", "recv_wall_ns", "release_ns", "release_wall_ns",
           "forward_wall_ns", "dropped", "epoch", "fate", "copy", "corrupt", "size_bytes")
FATES = ("delivered", "lost", "queue_drop")   # netem.impair's DELIVERED, LOST, QUEUE_DROP
TYPES = {"direction": "string", "seq": "int64", "send_t_ns": "int64", "send_wall_ns": "int64",
         "recv_wall_ns": "int64", "release_ns": "int64", "release_wall_ns": "int64", "forward_wall_ns": "int64",
         "dropped": "bool", "epoch": "int32", "fate": "string", "copy": "bool", "corrupt": "bool",
         "size_bytes": "int32"}
PARQUET = "messages.parquet"
_PART = re.compile(r"messages(?:\.(\d+))?\.csv")


def csv_name(part: int) -> str:
    """The file of the proxy's part-th start (0: the first)."""
    return "messages.csv" if part == 0 else f"messages.{part}.csv"


def csv_parts(netem_dir: Path) -> list[tuple[int, Path]]:
    """(part, path) of the proxy's CSV logs in netem_dir, in the order the proxy wrote them."""
    found = [(int(m.group(1) or 0), p) for p in netem_dir.glob("messages*.csv") if (m := _PART.fullmatch(p.name))]
    return sorted(found)


CSV_SLICE_BYTES = 4 << 20   # a log read a slice at a time: whole lines of about this many bytes


def csv_batches(path: Path, columns: list[str]):
    """The record batches of one CSV part of the log, the columns named (as TYPES says), parsed a
    slice of CSV_SLICE_BYTES of whole lines at a time: memory bounded whatever the log's length
    (Arrow's streaming CSV reader reads ahead without bound: +330 MB for the 270 MB log of a 900 s
    run, against +37 MB this way). ValueError naming the file for a line that is not the log's."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    convert = pcsv.ConvertOptions(column_types={name: getattr(pa, TYPES[name] if TYPES[name] != "bool" else "bool_")()
                                                for name in columns}, include_columns=columns)
    with open(path, "rb") as fh:
        read = pcsv.ReadOptions(column_names=fh.readline().decode().rstrip("\n").split(","), use_threads=False)
        rest = b""
        while True:
            block = fh.read(CSV_SLICE_BYTES)
            data = rest + block
            cut = data.rfind(b"\n") + 1 if block else len(data)
            data, rest = data[:cut], data[cut:]
            if data:
                try:
                    yield from pcsv.read_csv(pa.py_buffer(data), read_options=read, convert_options=convert).to_batches()
                except pa.ArrowInvalid as exc:
                    raise ValueError(f"{path}: {exc}") from None
            if not block:
                return


def to_parquet(netem_dir: Path) -> str | None:
    """Convert netem_dir's CSV logs into netem_dir/messages.parquet and remove them (None), or
    leave them as they are and say why (the reason)."""
    if not csv_parts(netem_dir):
        return "no message log"
    why = in_child("netem.messagelog", netem_dir)
    if why is not None or not (netem_dir / PARQUET).exists():
        return why or "no table written"
    for _, path in csv_parts(netem_dir):
        path.unlink()
    return None


def _convert(netem_dir: Path) -> None:
    import pyarrow as pa
    import pyarrow.csv as pcsv
    import pyarrow.parquet as pq

    types = {name: getattr(pa, kind if kind != "bool" else "bool_")() for name, kind in TYPES.items()}
    tables = []
    for part, path in csv_parts(netem_dir):
        try:
            t = pcsv.read_csv(path, convert_options=pcsv.ConvertOptions(column_types=types,
                                                                        include_columns=list(COLUMNS)))
        except (pa.ArrowInvalid, OSError) as exc:
            raise ValueError(f"{path}: {exc}") from None
        tables.append(t.append_column("part", pa.array([part] * t.num_rows, pa.int16())))
    # Sorted by part, direction, sequence and copy (a stable sort: the proxy's order among a
    # message's copies stays): delta encoding then sees steady columns, 3.26 -> 2.51 MB for a
    # 100 s lockstep log whose directions the proxy had interleaved. Forward order is
    # forward_wall_ns's.
    table = pa.concat_tables(tables).sort_by([("part", "ascending"), ("direction", "ascending"),
                                              ("seq", "ascending"), ("copy", "ascending")])
    tmp = netem_dir / f".{PARQUET}.partial"
    # Integers delta-encoded (times and sequence numbers grow almost steadily: 40 % smaller than
    # with dictionaries, measured on a 5 s real-time log), strings by dictionary, all zstd.
    ints = [f.name for f in table.schema if pa.types.is_integer(f.type)]
    strings = [f.name for f in table.schema if pa.types.is_string(f.type)]
    pq.write_table(table, tmp, compression="zstd", use_dictionary=strings,
                   column_encoding={name: "DELTA_BINARY_PACKED" for name in ints})
    os.replace(tmp, netem_dir / PARQUET)


def in_child(module: str, directory: Path) -> str | None:
    """Run `python -m module directory`, a conversion that writes Parquet (see child_main): None
    once it succeeded, else why not (its last line of error)."""
    res = subprocess.run([sys.executable, "-m", module, str(directory)], stdin=subprocess.DEVNULL,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    if res.returncode != 0:
        return (res.stderr.strip().splitlines() or [f"exit {res.returncode}"])[-1]
    return None


def child_main(convert: Callable[[Path], None], usage: str, argv: list[str] | None = None) -> None:
    """The main of a conversion child: convert(Path(DIR)), then os._exit (status 0; 1 with the
    error on stderr; 2 with the usage), never an interpreter exit (see the module's docstring)."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        sys.stderr.write(f"usage: {usage}\n")
        os._exit(2)
    try:
        convert(Path(args[0]))
    except Exception as exc:   # reported to the launcher, which keeps what it had
        sys.stderr.write(f"{usage.split()[2].rsplit('.', 1)[-1]}: {exc}\n")
        sys.stderr.flush()
        os._exit(1)
    sys.stderr.flush()
    os._exit(0)


def main(argv: list[str] | None = None) -> None:
    child_main(_convert, "python -m netem.messagelog NETEM_DIR", argv)


if __name__ == "__main__":
    main()
