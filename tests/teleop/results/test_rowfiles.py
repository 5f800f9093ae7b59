"""A networked run's rows assembled chunk by chunk: memory bounded by the chunk, not the run, and
the same numbers as the in-process run read in the same chunks."""

import math
import tracemalloc
from pathlib import Path

import numpy as np

from teleop.apps.launch import launch
from teleop.config import scenario, system
from teleop.results import metrics, rowfiles
from teleop.runners import inprocess as runner

SCENARIO = Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"
CHUNK = 500


def test_rows_are_assembled_in_chunks_within_a_bound_and_equal_the_in_process_run(tmp_path, monkeypatch,
                                                                                  same_trajectory):
    ov = ['link.dropouts=[["both", 1.0, 0.3]]']   # bridges and a stop: the supervision's random reads
    rs = system.spec(scenario.load(SCENARIO, ov), "s2", "B", 3, 3.0)
    out = tmp_path / "run"
    launch(rs, SCENARIO, ov, "lockstep", out, direct=False, force=False, progress=False, keep_raw=True,
           level="summary")
    rows_bytes = sum((out / site / "rows.f64").stat().st_size for site in rowfiles.SITES)
    monkeypatch.setattr(metrics, "CHUNK_ROWS", CHUNK)   # the metrics' chunks, in memory and on disk
    k_g, period_s = rs.scenario.coupling.k_g, rs.period_ns * 1e-9
    tracemalloc.start()
    with rowfiles.RowFiles(out, rs.laws, rs.period_ns, chunk_rows=CHUNK) as rows:
        got = {**metrics.figure8(rows, k_g), **metrics.channel_metrics(rows, k_g, period_s),
               "supervision": metrics.supervision_metrics(rows, period_s, truth_known=True)}
        rowfiles.write_npz(tmp_path / "trajectory.npz", rows, rows.names)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert rows.n == rs.n_ticks and rows.chunks_read == 2 * math.ceil(rows.n / CHUNK)
    assert peak < rows_bytes / 4, (peak, rows_bytes)
    assert not list(out.glob(f"*/{rowfiles.COLUMNS_FILE}"))   # removed on close
    ref = runner.simulate(rs)   # its metrics read the same chunks of CHUNK rows
    same_trajectory(dict(np.load(tmp_path / "trajectory.npz")), ref.trajectory)
    assert ref.metrics["supervision"]["follower"]["safe_stops"] == 1
    for key, value in got.items():
        assert value == ref.metrics[key], key
