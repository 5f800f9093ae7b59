"""What a run's live operator did, for metrics.json["operator"] (teleop/results/assemble.py), from
the leader's operator stream (stream.py) and, for the console, what its pages reported
(console.py's CONSOLE_FILE):

| key            | what                                                                     |
|----------------|--------------------------------------------------------------------------|
| latency_ms     | input latency, p50 / p99 / max [ms]: from the input's reading (the page's event, the device's report) to the leader tick that took it |
| count          | the inputs the ticks took (each one a latency above)                      |
| engaged_s      | how long the hands drove [s]                                              |
| refused_ticks  | ticks the stream's writer could not take (it fell behind: stream.py), 0 normally |
| redraw_hz      | the controlling page's redraw rate, p50 / min over its reports (one a second), and their count; None without a console |
| pages          | the pages the console served (None without a console)                     |

Latencies are read on one wall clock when the page or the device is on the leader's machine;
from another machine they include the two clocks' offset.
"""

import json
from pathlib import Path

import numpy as np

from teleop.operator import stream
from teleop.operator.console import CONSOLE_FILE


def _spread(x: np.ndarray, low: str = "max") -> dict:
    if x.size == 0:
        return {"p50": None, "p99": None, low: None}
    edge = np.max(x) if low == "max" else np.min(x)
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)), low: float(edge)}


def operator_metrics(leader_dir: Path, period_s: float) -> dict | None:
    """The table above for the run whose leader wrote leader_dir; None when it had no live source."""
    path = Path(leader_dir) / stream.FILE_NAME
    if not path.is_file():
        return None
    latency, engaged, refused = stream.read_report(path)
    latency = latency[np.isfinite(latency)]
    out = {"latency_ms": _spread(latency), "count": int(latency.size), "engaged_s": float(np.sum(engaged) * period_s),
           "refused_ticks": refused, "redraw_hz": None, "pages": None}
    console = Path(leader_dir) / CONSOLE_FILE
    if console.is_file():
        info = json.loads(console.read_text())
        hz = np.array([r["hz"] for r in info["redraw"] if r["role"] == "control"], dtype=float)
        spread = _spread(hz, low="min")
        out["redraw_hz"] = {"p50": spread["p50"], "min": spread["min"], "count": int(hz.size)}
        out["pages"] = info["pages"]
    return out
