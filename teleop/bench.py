"""`make bench`: the speed figures, printed. Machines here are shared and noisy, so each figure is
the median of several repetitions, and comparisons are ratios measured in the same run.
"""

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

from teleop import runner, scenario, system
from teleop.sweep import run_sweep

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


def _median_time(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_inprocess(repeat: int) -> None:
    sc = scenario.load(SCENARIOS / "test_b.toml")
    rs = system.spec(sc, "s2", "B")
    runner.simulate(system.spec(sc, "s2", "B", duration_s=0.1))  # load the compiled kernels
    wall = _median_time(lambda: runner.simulate(rs), repeat)
    fine = scenario.load(SCENARIOS / "test_b.toml", [f"run.substeps={2 * sc.run.substeps}"])
    m1 = runner.simulate(rs).metrics
    m2 = runner.simulate(system.spec(fine, "s2", "B")).metrics
    worst = max(abs(m1[k] - m2[k]) / abs(m2[k]) for k in ("rms_qdot_m", "rms_zdot_s", "rms_e_v", "rms_e_w"))
    print(f"in-process Test B s2, {rs.duration_s:g} s at h = {1e3 / sc.run.exchange_hz / sc.run.substeps:g} ms: "
          f"median {wall:.3f} s wall over {repeat} runs = {rs.duration_s / wall:.0f}x real time "
          f"(target <= 1 s); halving h moves the Figure 8 metrics by at most {100 * worst:.3f} % (target < 1 %)")


def bench_sweep(jobs: int) -> None:
    sc = scenario.load(SCENARIOS / "test_c.toml")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        rows = run_sweep(sc, Path(tmp) / "c", seeds=5, jobs=jobs, duration_s=None, force=False)
        wall = time.perf_counter() - t0
    print(f"Test C sweep, {len(rows)} runs of {sc.run.duration_s:g} s on {jobs} workers: {wall:.1f} s wall "
          f"(target <= 30 s), {wall / len(rows) * jobs:.2f} s per run per worker")


def _launch(clock: str, duration_s: float, tmp: Path, secure: Path | None = None, rt_priority: int | None = None) -> dict:
    from teleop.launch import launch

    path = SCENARIOS / "test_b.toml"
    rs = system.spec(scenario.load(path), "s2", "B", None, duration_s)
    out = tmp / f"{clock}-{duration_s:g}{'-tls' if secure else ''}{f'-rt{rt_priority}' if rt_priority else ''}"
    return launch(rs, path, [], clock, out, direct=False, force=False, progress=False, secure=secure,
                  rt_priority=rt_priority)


def _fmt(p: dict) -> str:
    return f"p50 {p['p50']:.3f} / p99 {p['p99']:.3f} / max {p['max']:.3f} ms"


RT_PRIORITY = 10   # the SCHED_FIFO priority of the second real-time run, where the system allows it


def _print_realtime(m: dict, head: str) -> None:
    for site in ("leader", "follower"):
        t = m["timing"][site]
        print(f"{head}, {site}: tick lateness {_fmt(t['tick_lateness_ms'])} (target p99 <= 2 ms), "
              f"overruns {t['overruns']}, drift {t['drift_ms']:.3f} ms (target <= 5 ms)")
    for d in ("d1", "d2"):
        link = m["link"][d]
        print(f"{head}, {d}: achieved - imposed delay {_fmt(link['delay_error_ms'])} "
              f"(target p50 <= 1, p99 <= 3 ms); sent {link['sent']}, delivered {link['delivered']}")


def bench_networked() -> None:
    """Real time, 100 s, twice: under the normal scheduler (as `teleop launch` runs by default),
    then, where the system allows it, with every process under SCHED_FIFO (--rt-priority); then
    lockstep, 100 s, and its equality with the in-process run."""
    from teleop import pacing

    with tempfile.TemporaryDirectory() as tmp:
        short = _launch("realtime", 10.0, Path(tmp))
        m = _launch("realtime", 100.0, Path(tmp))
        _print_realtime(m, "realtime 100 s, normal scheduler")
        for name, p in m["processes"].items():
            print(f"realtime, {name}: CPU {p['cpu_s']:.1f} s over 100 s ({p['cpu_s']:.0f} %), peak RSS "
                  f"{p['max_rss_mb']:.0f} MB at 100 s vs {short['processes'][name]['max_rss_mb']:.0f} MB at 10 s")
        for site, sv in m["supervision"].items():
            print(f"realtime 100 s, {site} link: " + ", ".join(f"{k} {v:.3f} s" for k, v in sv["time_in_state_s"].items())
                  + f"; safe stops {sv['safe_stops']}, longest bridge {sv['longest_bridge_s'] * 1e3:.0f} ms")
        try:
            pacing.probe_priority(RT_PRIORITY)
        except pacing.PriorityError as exc:
            print(f"realtime 100 s, SCHED_FIFO: not run ({exc})")
        else:
            _print_realtime(_launch("realtime", 100.0, Path(tmp), rt_priority=RT_PRIORITY),
                            f"realtime 100 s, SCHED_FIFO {RT_PRIORITY}")
        ls = _launch("lockstep", 100.0, Path(tmp))
        print(f"lockstep 100 s Test B s2: {ls['wall_s']:.1f} s wall including start-up (target <= 30 s)")
        import numpy as np

        rs = system.spec(scenario.load(SCENARIOS / "test_b.toml"), "s2", "B", None, 100.0)
        ref = runner.simulate(rs)
        got = np.load(Path(tmp) / "lockstep-100" / "trajectory.npz")
        differ = [k for k, v in ref.trajectory.items() if not np.array_equal(got[k], v, equal_nan=True)]
        same = not differ and ls["events"] == ref.metrics["events"]
        print(f"lockstep 100 s vs teleop simulate: {'bit-for-bit equal' if same else 'DIFFER in ' + ', '.join(differ or ['events'])}"
              f" ({len(ref.trajectory)} arrays, {rs.n_ticks} ticks)")


def _site_loop_cpu(site_name: str, rs, ticks: int, out: Path, sink) -> float:
    """CPU seconds per tick of a site's loop body: its exchange step (teleop/exchange.py) and its
    row recorder, with the Rerun sink attached if sink is not off. Process CPU time, so the
    recording's background threads count."""
    import numpy as np

    from teleop import exchange, netsite, recording, trajectory

    site = netsite._Leader(rs) if site_name == "leader" else netsite._Follower(rs)
    out.mkdir(parents=True, exist_ok=True)
    rec = recording.open_recording(sink, "bench", out, site_name)
    columns = trajectory.LEADER_COLUMNS if site_name == "leader" else trajectory.FOLLOWER_COLUMNS
    log = recording.SiteLog(rec, site_name, columns, recording.Geometry.of(rs), rs.period_ns) if rec else None
    recorder = netsite._Recorder(out / "rows.f64", site.width, sink=log and log.rows, step=log and log.step)
    arrived, held, used, ev, body = (np.zeros((1, exchange.ARRIVED_WIDTH)), np.zeros(4), np.empty(4), np.zeros(4),
                                     np.empty(4))
    prof = system.link(rs).delay(site.inbound).compiled()
    n_sub = rs.scenario.run.substeps
    h = rs.period_ns * 1e-9 / n_sub
    c0 = time.process_time()
    for j in range(ticks):
        t0 = runner.tick_time(j, rs.period_ns)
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

    from teleop.launch import launch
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


def _round_trip_us(certdir: Path | None, n: int = 3000, warm: int = 300) -> tuple[float, float]:
    """Median and p99 [us] of a 100-byte state's round trip client -> router -> client, the router
    echoing from a Python subscriber (the proxy's path without the delay), plain or secured."""
    import threading

    from teleop import transport
    from teleop.launch import free_port

    k = transport.keys("bench")
    tls = (lambda name: transport.TlsFiles.in_dir(certdir, name)) if certdir else (lambda name: None)
    ep = f"{'tls' if certdir else 'tcp'}/127.0.0.1:{free_port()}"
    router_conf = transport.make_config("router", listen=[ep], tls=tls("netem"),
                                        access=transport.access_control(k) if certdir else None)
    with transport.Link(router_conf) as router, \
            transport.Link(transport.make_config("client", connect=[ep], tls=tls("leader"))) as site:
        raw, delivered = router.subscribe(k.raw("leader")), router.publisher(k.delivered("leader"))
        inbox, outlet = site.subscribe(k.delivered("leader")), site.publisher(k.raw("leader"))
        outlet.wait_matched(2.0)
        delivered.wait_matched(2.0)
        done = threading.Event()

        def echo() -> None:
            while not done.is_set():
                item = raw.get(timeout_s=0.1)
                if item is not None:
                    delivered.put(item.payload)

        echoer = threading.Thread(target=echo)
        echoer.start()
        times = []
        try:
            for _ in range(warm + n):
                t0 = time.perf_counter_ns()
                outlet.put(bytes(100))
                if inbox.get(timeout_s=1.0) is None:
                    raise RuntimeError("round trip lost")
                times.append(time.perf_counter_ns() - t0)
        finally:
            done.set()
            echoer.join()
    rtt = sorted(times[warm:])
    return statistics.median(rtt) * 1e-3, rtt[int(0.99 * len(rtt))] * 1e-3


def bench_tls(duration_s: float = 10.0, pairs: int = 2) -> None:
    """What --secure (TLS on every link, mutual certificates, the router's access rules) costs in
    real time: plain and secured runs of Test B s2 alternated `pairs` times (the host's load drifts),
    the same timing figures, the median of each; then the bare round trip through a router."""
    from teleop import certs

    runs: dict[str, list[dict]] = {"plain": [], "TLS": []}
    with tempfile.TemporaryDirectory() as tmp:
        certs.create(Path(tmp) / "certs")
        for k in range(pairs):
            runs["plain"].append(_launch("realtime", duration_s, Path(tmp) / f"{k}"))
            runs["TLS"].append(_launch("realtime", duration_s, Path(tmp) / f"{k}", secure=Path(tmp) / "certs"))

    def median(kind: str, get) -> float:
        return statistics.median(get(m) for m in runs[kind])

    head = f"realtime {duration_s:g} s x {pairs}, plain -> TLS"
    for site in ("leader", "follower"):
        a, b = (median(kind, lambda m: m["timing"][site]["tick_lateness_ms"]["p99"]) for kind in runs)
        print(f"{head}, {site}: tick lateness p99 {a:.3f} -> {b:.3f} ms ({b - a:+.3f} ms)")
    for d in ("d1", "d2"):
        a50, b50 = (median(kind, lambda m: m["link"][d]["delay_error_ms"]["p50"]) for kind in runs)
        a99, b99 = (median(kind, lambda m: m["link"][d]["delay_error_ms"]["p99"]) for kind in runs)
        print(f"{head}, {d}: delay error p50 {a50:.3f} -> {b50:.3f} ms ({b50 - a50:+.3f}), "
              f"p99 {a99:.3f} -> {b99:.3f} ms ({b99 - a99:+.3f})")
    for name in runs["plain"][0]["processes"]:
        a, b = (median(kind, lambda m: m["processes"][name]["cpu_s"]) for kind in runs)
        print(f"{head}, {name}: CPU {a:.1f} -> {b:.1f} s")
    with tempfile.TemporaryDirectory() as tmp:
        certs.create(Path(tmp), ["netem", "leader"])
        trips = {"plain": [], "TLS": []}
        for _ in range(pairs):
            trips["plain"].append(_round_trip_us(None))
            trips["TLS"].append(_round_trip_us(Path(tmp)))
    (a50, a99), (b50, b99) = ((statistics.median(t[0] for t in trips[kind]), statistics.median(t[1] for t in trips[kind]))
                              for kind in trips)
    print(f"round trip site -> router -> site, plain -> TLS: median {a50:.0f} -> {b50:.0f} us ({b50 - a50:+.0f}), "
          f"p99 {a99:.0f} -> {b99:.0f} us ({b99 - a99:+.0f})")


def _cpu_steal() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs so far (/proc/stat), None where there is none."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:9]
    except OSError:
        return None
    values = [int(v) for v in fields]
    return values[7], sum(values)


def bench_host(seconds: float = 5.0) -> None:
    """What this host gives a lone real-time loop right now: the reference for the real-time tails
    (one 1 kHz loop paced like a site's, teleop.pacing, nothing else of ours running)."""
    from teleop import pacing

    pacing.tighten_timer_slack()
    n = int(seconds * 1000)
    start = time.perf_counter_ns() + 10_000_000
    late = sorted(pacing.pace(start + j * 1_000_000) for j in range(n))
    print(f"host: a lone 1 kHz paced loop, {seconds:g} s: lateness p50 {late[n // 2] * 1e-6:.3f} / "
          f"p99 {late[int(0.99 * n)] * 1e-6:.3f} / max {late[-1] * 1e-6:.3f} ms")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.bench", description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--only", choices=["inprocess", "sweep", "networked", "recording", "tls"], action="append")
    args = p.parse_args(argv)
    only = set(args.only or ["inprocess", "sweep", "networked", "recording", "tls"])
    steal0 = _cpu_steal()
    bench_host()
    if "inprocess" in only:
        bench_inprocess(args.repeat)
    if "sweep" in only:
        bench_sweep(args.jobs)
    if "networked" in only:
        bench_networked()
    if "recording" in only:
        bench_recording(args.repeat)
    if "tls" in only:
        bench_tls()
    steal1 = _cpu_steal()
    if steal0 and steal1 and steal1[1] > steal0[1]:
        print(f"host: CPU steal during the bench {100 * (steal1[0] - steal0[0]) / (steal1[1] - steal0[1]):.1f} % "
              f"(time the hypervisor gave this machine's CPUs to others)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
