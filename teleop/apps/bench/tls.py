"""The `tls` group: what --secure costs in real time, and the bare round trip through a router."""

import statistics
import tempfile
import time
from pathlib import Path

from teleop.apps.bench.realtime import run_launch


def _round_trip_us(certdir: Path | None, n: int = 3000, warm: int = 300) -> tuple[float, float]:
    """Median and p99 [us] of a 100-byte state's round trip client -> router -> client, the router
    echoing from a Python subscriber (the proxy's path without the delay), plain or secured."""
    import threading

    from teleop.apps.launch import free_port
    from teleop.net import security, transport
    from teleop.net.keys import Keys

    k = Keys("bench")
    tls = (lambda name: security.TlsFiles.in_dir(certdir, name)) if certdir else (lambda name: None)
    ep = f"{'tls' if certdir else 'tcp'}/127.0.0.1:{free_port()}"
    router_conf = transport.make_config("router", listen=[ep], tls=tls("netem"),
                                        access=security.access_control(k) if certdir else None)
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
    from teleop.net import certs

    runs: dict[str, list[dict]] = {"plain": [], "TLS": []}
    with tempfile.TemporaryDirectory() as tmp:
        certs.create(Path(tmp) / "certs")
        for k in range(pairs):
            runs["plain"].append(run_launch("realtime", duration_s, Path(tmp) / f"{k}", insecure=True))
            runs["TLS"].append(run_launch("realtime", duration_s, Path(tmp) / f"{k}", secure=Path(tmp) / "certs"))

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
