"""metrics.json["operator"] (teleop/operator/report.py): the input latency of the inputs the ticks
took, how long the hands drove, and the controlling page's redraw rate."""

import json

import numpy as np
import pytest

from teleop.operator import console, stream
from teleop.operator.report import operator_metrics
from teleop.operator.safety import Hands, Sample


def test_the_operator_s_figures_come_from_the_stream_and_the_console_s_pages(tmp_path):
    assert operator_metrics(tmp_path, 1e-3) is None   # no live source: no stream
    writer = stream.StreamWriter(tmp_path / stream.FILE_NAME)
    s = Sample(0.0, (0.0, -1.0), (), True)
    for j in range(1000):   # an input every 10th tick, 1..100 ms late; the hands on for 400 ticks
        writer.add(j * 1e-3, Hands(200 <= j < 600, "engaged", s), (0.0, 0.0), (0.0, 0.0),
                   float(j // 10 + 1) if j % 10 == 0 else np.nan)
    writer.close()
    m = operator_metrics(tmp_path, 1e-3)
    assert m["count"] == 100 and m["latency_ms"]["max"] == 100.0 and m["latency_ms"]["p50"] == pytest.approx(50.5)
    assert m["engaged_s"] == pytest.approx(0.4) and m["redraw_hz"] is None and m["pages"] is None
    assert m["refused_ticks"] == 0
    (tmp_path / console.CONSOLE_FILE).write_text(json.dumps({"pages": 2, "redraw": [
        {"t_s": 1.0, "hz": 60.0, "role": "control"}, {"t_s": 2.0, "hz": 45.0, "role": "control"},
        {"t_s": 2.0, "hz": 5.0, "role": "viewer"}]}))
    m = operator_metrics(tmp_path, 1e-3)
    assert m["redraw_hz"] == {"p50": 52.5, "min": 45.0, "count": 2} and m["pages"] == 2   # the viewer's not counted
