"""The `recording` group: what the Rerun sink (saving) adds to a site's per-tick CPU time."""

import statistics
import tempfile
import time
from pathlib import Path

from teleop.apps.bench.table import SCENARIOS
from teleop.config import system, scenario


def _site_loop_cpu(site_name: str, rs, ticks: int, out: Path, sink) -> float:
    """CPU seconds per tick of a site's loop body: its exchange step (teleop/link/exchange.py) and its
    row recorder, with the Rerun sink attached if sink is not off. Process CPU time, so the
    recording's background threads count."""
    import numpy as np

    from teleop import recording
    from teleop.link import exchange
    from teleop.results import trajectory
    from teleop.site import outputs, sites

    site = sites.Leader(rs) if site_name == "leader" else sites.Follower(rs)
    out.mkdir(parents=True, exist_ok=True)
    rec = recording.open_recording(sink, "bench", out, site_name)
    log = recording.SiteLog(rec, site_name, site.columns, recording.Geometry.of(rs), rs.period_ns) if rec else None
    recorder = outputs.Recorder(out / "rows.f64", trajectory.records(outputs.FLUSH_ROWS, site.width),
                                 sink=log and log.rows, step=log and log.step)
    from teleop.kernels.body import BODY_WIDTH, REMOTE_WIDTH

    arrived, held, used, ev, body = (np.zeros((1, exchange.ARRIVED_WIDTH)), np.zeros(BODY_WIDTH),
                                     np.empty(REMOTE_WIDTH), np.zeros(4), np.empty(BODY_WIDTH))
    prof = system.link(rs).delay(site.inbound).compiled()
    n_sub = rs.scenario.run.substeps
    h = rs.period_ns * 1e-9 / n_sub
    c0 = time.process_time()
    for j in range(ticks):
        t0 = exchange.tick_time(j, rs.period_ns)
        arrived[0, 0], arrived[0, 1] = j, t0
        site.step(arrived, 1, held, t0, h, n_sub, True, prof, 0.0, float(j), used, ev, recorder.row(), body)
        recorder.commit()
    recorder.close()
    if rec:
        rec.close()
    return (time.process_time() - c0) / ticks


def bench_recording(repeat: int, ticks: int = 20_000, duration_s: float = 10.0) -> None:
    """What the Rerun sink (saving) adds to a site's per-tick CPU time.

    - The site's per-tick CPU time: a networked site's whole loop (receive, supervise, tick,
      record, publish; `loop_cpu_s` in its meta.json), lockstep runs of duration_s, --rerun off.
    - The sink's share of it: the site's loop body (its tick and its row recorder, the same code)
      in this process, without and with the sink, interleaved; process CPU time, so the
      recording's own threads count. Measured there because the networked loop's CPU varies by
      tens of µs per tick from run to run on shared cores, more than the sink costs.
    The ratio is (loop + sink) / loop, median of repeat; the networked runs with the sink on are
    printed too (same measurement, with that noise)."""
    import json

    from teleop.apps.launch import launch
    from teleop.recording import RerunSink

    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s2", "B", None, duration_s)
    loop = {(site, mode): [] for site in ("leader", "follower") for mode in ("off", "save")}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat):
            for mode in ("off", "save"):
                out = Path(tmp) / f"{mode}-{k}"
                launch(rs, path, [], "lockstep", out, direct=False, force=False, progress=False, rerun=RerunSink(mode))
                for site in ("leader", "follower"):
                    meta = json.loads((out / site / "meta.json").read_text())
                    loop[site, mode].append(meta["loop_cpu_s"] / meta["rows"])
        body = system.spec(scenario.load(path), "s2", "B", None, ticks / 1000.0)
        for site in ("leader", "follower"):
            _site_loop_cpu(site, body, 1000, Path(tmp) / "warm", RerunSink("save"))  # kernels, imports
            off, on = [], []
            for k in range(repeat):
                off.append(_site_loop_cpu(site, body, ticks, Path(tmp) / f"{site}-off-{k}", RerunSink("off")))
                on.append(_site_loop_cpu(site, body, ticks, Path(tmp) / f"{site}-on-{k}", RerunSink("save")))
            sink = statistics.median(on) - statistics.median(off)
            whole = statistics.median(loop[site, "off"])
            print(f"rerun sink, {site}: site loop {whole * 1e6:.0f} us/tick CPU (lockstep, networked), "
                  f"the sink adds {sink * 1e6:.1f} us/tick (loop body {statistics.median(off) * 1e6:.1f} -> "
                  f"{statistics.median(on) * 1e6:.1f} us): ratio {(whole + sink) / whole:.3f} (target <= 1.10); "
                  f"networked with the sink: {statistics.median(loop[site, 'save']) * 1e6:.0f} us/tick; "
                  f"median of {repeat}")
