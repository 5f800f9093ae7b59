"""The `operator` group: what the web console costs the leader, and how fast it answers, with a
real page connected: Debian's chromium, headless, driven by Playwright (the bench's only browser;
docs/operator.md). Runs of Test B s2 with the console and without it (the script's operator)
alternate `pairs` times (the host's load drifts); each figure is the median over the pairs.

The browser is started before the run (a person's is open already), at nice BROWSER_NICE (it
draws in software here, on the run's two cores; one run at nice 0 is printed for reference); the
page opens the console's URL once the leader has written it, then holds W for 0.4 s and lets go
for 0.1 s, all run long: an input event every quarter second besides the input it sends at each
of its frames. Read from each run's metrics.json: the leader's tick lateness p99 and its CPU; the input latency
(the page's event or frame to the leader tick that took it, metrics.json["operator"]); the
page's redraw rate (counted with requestAnimationFrame, reported each second).
"""

import shutil
import statistics
import tempfile
import threading
from pathlib import Path

from teleop.apps.bench.realtime import run_launch
from teleop.apps.bench.table import target, target_at_least

CHROMIUM = "/usr/bin/chromium"
CONSOLE = ("operator.source=console",)
# The page's browser yields the CPU to the run's processes: headless chromium draws the page in
# software (no GPU here) on the two cores the three real-time processes share, which a person's
# browser, drawing on its GPU or on another machine, does not. One more run at nice 0 is printed
# beside the target's, for reference.
BROWSER_NICE = 19


def _browser(tmp: Path, nice: int) -> str:
    """The browser's executable: chromium itself, or a script that starts it at that nice value
    (its every process inherits it). Chromium raises the priority of its compositor and I/O
    threads where it may (nice -8, as root): the script takes that right from it first
    (CAP_SYS_NICE, with setpriv where there is one), so that all of it stays at `nice`."""
    if not nice:
        return CHROMIUM
    keep_nice = "setpriv --inh-caps=-sys_nice --bounding-set=-sys_nice " if shutil.which("setpriv") else ""
    script = tmp / f"chromium-nice{nice}"
    script.write_text(f'#!/bin/sh\nexec {keep_nice}nice -n {nice} {CHROMIUM} "$@"\n')
    script.chmod(0o755)
    return str(script)


def _driven(duration_s: float, tmp: Path, tag: str, nice: int = BROWSER_NICE) -> dict:
    """A real-time launch with the console, a headless page driving it (its browser at `nice`);
    its metrics."""
    from playwright.sync_api import sync_playwright

    result, errors = {}, []

    def launch():
        try:
            result["m"] = run_launch("realtime", duration_s, tmp, overrides=CONSOLE, tag=tag)
        except BaseException as exc:   # raised below, in the bench's thread
            errors.append(exc)

    run = threading.Thread(target=launch)
    with sync_playwright() as p:
        # The browser is open before the run starts, as a person's is: its launch is not the console's cost.
        browser = p.chromium.launch(executable_path=_browser(tmp, nice), args=["--no-sandbox"])
        browser.new_page().goto("about:blank")
        run.start()
        try:
            url = None
            while url is None and run.is_alive():
                found = next(iter(tmp.glob(f".realtime-{duration_s:g}{tag}.partial-*/leader/console.url")), None)
                url = found.read_text().strip() if found else None
                run.join(0.1)
            if url is not None:
                page = browser.new_page()
                page.goto(url)
                page.wait_for_selector("text=You control the robot.", timeout=60_000)
                while run.is_alive():
                    page.keyboard.down("KeyW")
                    page.wait_for_timeout(400)
                    page.keyboard.up("KeyW")
                    page.wait_for_timeout(100)
        finally:
            browser.close()
    run.join()
    if errors:
        raise errors[0]
    return result["m"]


def bench_operator(duration_s: float = 20.0, pairs: int = 2) -> None:
    if not Path(CHROMIUM).exists():
        print(f"operator: not run ({CHROMIUM} missing: apt-get install chromium)")
        return
    runs: dict[str, list[dict]] = {"without": [], "with": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(pairs):
            runs["without"].append(run_launch("realtime", duration_s, Path(tmp), tag=f"-script{k}"))
            runs["with"].append(_driven(duration_s, Path(tmp), f"-console{k}"))
        same = _driven(duration_s, Path(tmp), "-console-nice0", nice=0)

    def median(key, f):
        return statistics.median(f(m) for m in runs[key])

    late = {k: median(k, lambda m: m["timing"]["leader"]["tick_lateness_ms"]["p99"]) for k in runs}
    cpu = {k: median(k, lambda m: m["processes"]["leader"]["cpu_s"] / duration_s) for k in runs}
    head = (f"operator, realtime {duration_s:g} s x {pairs}, without -> with the console and a headless chromium page "
            f"(nice {BROWSER_NICE})")
    print(f"{head}, leader: tick lateness p99 {late['without']:.3f} -> {late['with']:.3f} ms "
          f"({100 * (late['with'] / late['without'] - 1):+.0f} %, target <= +10 %); CPU {cpu['without']:.3f} -> "
          f"{cpu['with']:.3f} core ({cpu['with'] - cpu['without']:+.3f}, target <= +0.1)")
    print(f"operator, realtime {duration_s:g} s, the page's browser at nice 0 (reference), leader: tick lateness p99 "
          f"{same['timing']['leader']['tick_lateness_ms']['p99']:.3f} ms, CPU "
          f"{same['processes']['leader']['cpu_s'] / duration_s:.3f} core; input latency p99 "
          f"{same['operator']['latency_ms']['p99']:.2f} ms")
    ops = [m["operator"] for m in runs["with"]]
    lat = {q: statistics.median(o["latency_ms"][q] for o in ops) for q in ("p50", "p99", "max")}
    n = sum(o["count"] for o in ops)
    print(f"operator, input latency (the page's event or frame to the leader tick that took it): p50 {lat['p50']:.2f} "
          f"/ p99 {lat['p99']:.2f} / max {lat['max']:.2f} ms over {n} inputs (target p99 <= 20 ms)")
    hz = {q: statistics.median(o["redraw_hz"][q] for o in ops) for q in ("p50", "min")}
    seconds = sum(o["redraw_hz"]["count"] for o in ops)
    print(f"operator, the page's redraw rate: p50 {hz['p50']:.1f} Hz, lowest second {hz['min']:.1f} Hz over {seconds} s "
          "(target >= 30 Hz)")
    target("operator: the console's leader tick lateness p99, with/without", late["with"] / late["without"], 1.10, "x")
    target("operator: the console's leader CPU", cpu["with"] - cpu["without"], 0.1, "core", "+.3f")
    target("operator: input latency p99, page to tick", lat["p99"], 20.0, "ms")
    target_at_least("operator: the page's redraw rate, p50", hz["p50"], 30.0, "Hz", ".0f")
