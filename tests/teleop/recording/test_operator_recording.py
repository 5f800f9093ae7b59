"""The operator stream in the run's recording: the leader's ticks as /leader/operator, read back
with the SDK equal to the stream, and the blueprint's operator panels drawing them (a real-time
run's, driven from the console: tests/teleop/operator/test_console_run.py)."""

import numpy as np
import pyarrow.parquet as pq
import rrd_read

from teleop import recording
from teleop.config import scenario, system
from teleop.operator import stream
from teleop.operator.safety import Hands, Sample
from teleop.recording import blueprint, entities
from teleop.site import sites

SCENARIO = scenario.Path(__file__).resolve().parents[3] / "scenarios" / "test_b.toml"
TICKS = 2500   # two full blocks and a part


def _drive(writer: stream.StreamWriter) -> None:
    """A tick per ms: a pad's sample every 4th tick (axes, the right shoulder held from tick 500)."""
    for j in range(TICKS):
        held = j >= 500
        s = Sample(j * 1e-3, (0.25, -1.0, 0.0), (False,) * 5 + (held,) + (j % 2 == 0,), held, 0.0)
        hands = Hands(held and j >= 510, "engaged" if j >= 510 else "released", s)
        writer.add(j * 1e-3, hands, (1.0 if hands.engaged else 0.0, 0.0), (0.0, 0.0), float(j % 7) if j % 4 == 0 else np.nan)


def test_the_operator_stream_is_recorded_as_it_is_written_and_its_panels_draw_it(tmp_path):
    rs = system.spec(scenario.load(SCENARIO), "s2", "B")
    rec = recording.open_recording(recording.RerunSink("save"), "op", tmp_path, "leader", blueprint=rs.laws,
                                   operator=True)
    log = recording.SiteLog(rec, "leader", sites.Leader(rs).columns, recording.Geometry.of(rs), rs.period_ns)
    writer = stream.StreamWriter(tmp_path / stream.FILE_NAME)
    writer.sink = log.operator
    _drive(writer)
    assert len(log.pending) == 2          # the full blocks queued, each sent over later ticks
    writer.close()                        # and the rest
    rec.close()
    table = pq.read_table(tmp_path / stream.FILE_NAME).to_pydict()
    t, v = rrd_read.read_scalars(tmp_path / recording.FILE_NAME)[1][entities.operator_path()]
    assert np.array_equal(t, np.arange(TICKS) * rs.period_ns)
    fields = [s.field for s in entities.operator_series()]
    col = {f: v[:, i] for i, f in enumerate(fields)}
    assert np.array_equal(col["input_t"], table["input_t_s"])
    assert np.array_equal(col["axis_0"], [a[0] for a in table["axes"]]) and np.isnan(col["axis_3"]).all()
    assert col["buttons"][500] == (1 << 5) + (1 << 6) and col["buttons"][501] == 1 << 5 and col["buttons"][0] == 1 << 6
    assert np.array_equal(col["enable"], table["enable"]) and np.array_equal(col["engaged"], table["engaged"])
    assert np.array_equal(col["q_d_1"], table["q_d1"])
    assert np.array_equal(col["latency_ms"], table["latency_ms"], equal_nan=True)
    plots = rrd_read.plots(tmp_path / recording.FILE_NAME)
    names = {s.field: s.name for s in entities.operator_series()}
    for panel, shown in blueprint.OPERATOR_PANELS:
        lines = plots[panel]
        assert sorted(n for *_, n in lines) == sorted(shown), panel
        assert all(e == entities.operator_path() and names[f] == n for _, e, f, n in lines), panel


def test_a_run_without_a_live_source_has_no_operator_panel(tmp_path):
    rec = recording.open_recording(recording.RerunSink("save"), "no-op", tmp_path, "leader",
                                   blueprint=system.spec(scenario.load(SCENARIO), "s2", "B").laws)
    rec.close()
    assert not set(rrd_read.plots(tmp_path / recording.FILE_NAME)) & {p for p, _ in blueprint.OPERATOR_PANELS}
