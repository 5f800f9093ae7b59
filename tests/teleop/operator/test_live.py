"""A live source at the leader's ticks (teleop/operator/live.py): q_d written into the leader's
row, the safety rules applied with the tick's clock, every tick in the operator stream."""

import math
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
from scripted import Scripted

from teleop.config import scenario
from teleop.operator import stream
from teleop.operator.hand import hand_torque
from teleop.operator.live import LiveOperator
from teleop.operator.safety import Sample

SCENARIOS = scenario.Path(__file__).resolve().parents[3] / "scenarios"


def test_each_tick_writes_q_d_into_the_row_and_the_stream(tmp_path):
    sc = scenario.load(SCENARIOS / "paper.toml")
    rows, src, now = np.array([[-np.inf, np.inf, 0.0, 0.0]]), Scripted(), [0.0]
    op = LiveOperator(src, sc, rows, tmp_path / stream.FILE_NAME)
    op.start(lambda: now[0])
    x = np.array([0.1, -0.2, 0.3, 0.0])
    forward = (0.0, -1.0)
    plan = [(False, False), (True, False), (None, False), (None, True), (None, False)]   # (enable, link stopped)
    for j, (enable, stopped) in enumerate(plan):
        now[0] = j * 1e-3
        if enable is not None:   # read 20 ms ago on the wall clock
            src.next = Sample(now[0], forward, (False,) * 5 + (enable,), enable, time.time() * 1e3 - 20.0)
        op.tick(now[0], stopped, "safe_stop" if stopped else "ok", x, np.array([0.5, 0.0]), 0.1)
        if j == 1:
            assert tuple(rows[0, 2:]) == (1.0, 0.0)     # engaged: full forward's q_d
        if j == 2:
            op.report({"kind": "truth", "pose": [1.0, 2.0, 0.5], "d2": 0.2})
    assert tuple(rows[0, 2:]) == (0.0, 0.0)             # the stop took the hands off; held enable does not restart
    op.close()
    assert src.closed and [s["reason"] for s in src.shown] == ["released", "engaged", "engaged", "safe stop", "re-arm"]
    last = src.shown[-1]
    assert last["d1"] == 0.1 and last["follower"]["d2"] == 0.2 and src.shown[2]["follower"] is None
    assert 20.0 <= last["latency_ms"] < 1000.0 and last["pose"][0] == pytest.approx(5 * 0.5e-3)
    table = pq.read_table(tmp_path / stream.FILE_NAME).to_pydict()
    assert table["engaged"] == [False, True, True, False, False]
    # The input latency at the ticks that took a new input, from its reading on the wall clock.
    lat = table["latency_ms"]
    assert all(20.0 <= lat[j] < 1000.0 for j in (0, 1)) and all(math.isnan(lat[j]) for j in (2, 3, 4))
    assert table["q_d1"] == [0.0, 1.0, 1.0, 0.0, 0.0]
    assert (table["tau_h1"][1], table["tau_h2"][1]) == hand_torque(sc.hand(), (1.0, 0.0), (0.1, -0.2), (0.3, 0.0))[0]
    # What it recorded replays as the same q_d, tick by tick.
    replayed = stream.replay_rows(tmp_path / stream.FILE_NAME, 1e-3, 5e-4)
    assert list(replayed[:, 2]) == table["q_d1"]
