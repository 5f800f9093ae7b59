"""The operator stream is written while the run goes, in bounded memory (teleop/operator/stream.py):
the writer keeps one block of ticks, a thread appends the blocks to the file, the file takes its
name at close, and a block the writer's queue cannot take is counted, never waited for."""

import threading

import numpy as np
import pyarrow.parquet as pq

import waits
from teleop.operator import stream
from teleop.operator.safety import Hands, Sample


def _add(writer: stream.StreamWriter, ticks: int) -> None:
    for j in range(writer.n, writer.n + ticks):
        s = Sample(j * 1e-3, (0.5, -1.0), (False, True), True)
        writer.add(j * 1e-3, Hands(True, "engaged", s), (float(j), 0.0), (0.0, 0.0), 1.0 if j % 4 == 0 else np.nan)


def test_the_stream_is_written_while_the_run_goes_and_holds_one_block(tmp_path):
    path = tmp_path / stream.FILE_NAME
    writer = stream.StreamWriter(path)
    _add(writer, 2 * stream.GROUP_BLOCKS * stream.BLOCK + 500)
    assert len(writer.block["t_s"]) == 500     # all the writer holds of the run
    waits.until(lambda: writer.partial.exists() and writer.partial.stat().st_size > 0, 10.0,
                "the first row groups on disk before the run ends")
    assert not path.exists()                   # no file by the final name until it is whole
    writer.close()
    assert not writer.partial.exists()
    pf = pq.ParquetFile(path)
    assert pf.metadata.num_rows == writer.n and pf.metadata.num_row_groups == 3
    assert pf.metadata.metadata[stream.REFUSED_KEY] == b"0"
    q_d1 = pf.read(columns=["q_d1"]).column("q_d1").to_numpy()
    assert np.array_equal(q_d1, np.arange(writer.n, dtype=float))   # every tick once, in order


def test_a_block_the_writer_cannot_take_is_counted_not_waited_for(tmp_path, monkeypatch, capsys):
    gate = threading.Event()
    writes = pq.ParquetWriter

    class Stalled(writes):   # a disk that stalls until the gate opens
        def write_table(self, table, *args, **kwargs):
            gate.wait(30.0)
            return super().write_table(table, *args, **kwargs)

    monkeypatch.setattr(stream, "GROUP_BLOCKS", 1)
    monkeypatch.setattr(stream, "QUEUE_BLOCKS", 2)
    monkeypatch.setattr(stream.pq, "ParquetWriter", Stalled)
    path = tmp_path / stream.FILE_NAME
    writer = stream.StreamWriter(path)
    _add(writer, 10 * stream.BLOCK)            # the first block stalls the writer, two wait, the rest are refused
    refused = writer.refused
    assert refused >= 6 * stream.BLOCK and refused % stream.BLOCK == 0
    gate.set()
    writer.close()
    pf = pq.ParquetFile(path)
    assert pf.metadata.num_rows == writer.n - refused
    assert pf.metadata.metadata[stream.REFUSED_KEY] == str(refused).encode()
    assert f"{refused} ticks refused" in capsys.readouterr().err
