"""Health checks of the deployed processes (the Docker Compose `healthcheck`): cheap and read-only.

    python -m teleop.apps.health netem --listen tcp/0.0.0.0:7447
        healthy while a socket of this network namespace listens on the port: the proxy's router is
        up and the sites can connect (read from /proc/net/tcp and tcp6; no connection is made, so the
        router sees nothing).
    python -m teleop.apps.health leader --out DIR        (or follower)
        healthy while the site ticks: its record DIR/rows.f64 is flushed every 1000 ticks (1 s of
        real time), so it must be non-empty and modified within the last --stale seconds; or the site
        has finished (DIR/meta.json says "completed"). A site still warming up, waiting for its peers
        or hung is unhealthy, and so is one that ended otherwise ("terminated", "failed: REASON":
        the line names it).

Exit status 0 healthy, 1 not, with one line saying why (`docker inspect` shows it). The check
imports neither Zenoh nor Numba; set NUMBA_CACHE_DIR (to anything) when running it, so that
importing the `teleop` package skips keying the kernel cache too (docker/service.sh does).
"""

import argparse
import json
import sys
import time
from pathlib import Path

from teleop.errors import UserError

LISTEN_STATE = "0A"  # TCP_LISTEN in /proc/net/tcp
DEFAULT_STALE_S = 3.0


def listening_ports(proc_net: Path = Path("/proc/net")) -> set[int]:
    """The TCP ports some socket of this network namespace listens on."""
    ports = set()
    for name in ("tcp", "tcp6"):
        try:
            lines = (proc_net / name).read_text().splitlines()[1:]
        except OSError:
            continue
        for line in lines:
            fields = line.split()
            if len(fields) > 3 and fields[3] == LISTEN_STATE:
                ports.add(int(fields[1].rsplit(":", 1)[1], 16))
    return ports


def endpoint_port(endpoint: str) -> int:
    """The port of a Zenoh endpoint such as tcp/0.0.0.0:7447 or tls/[::]:7447#iface=eth0."""
    try:
        return int(endpoint.split("#", 1)[0].rsplit(":", 1)[1])
    except (IndexError, ValueError):
        raise UserError(f"endpoint {endpoint!r} has no port (expected e.g. tcp/0.0.0.0:7447)") from None


def check_proxy(listen: str, proc_net: Path = Path("/proc/net")) -> tuple[bool, str]:
    port = endpoint_port(listen)
    if port in listening_ports(proc_net):
        return True, f"netem listens on {port}"
    return False, f"nothing listens on {port} yet"


def check_site(site: str, out: Path, stale_s: float = DEFAULT_STALE_S, now_s: float | None = None) -> tuple[bool, str]:
    now_s = time.time() if now_s is None else now_s
    try:
        meta = json.loads((out / "meta.json").read_text())
    except (OSError, ValueError):
        meta = None
    if meta is not None:
        ok = meta.get("outcome") == "completed"
        return ok, f"{site} finished: {meta.get('outcome')}, {meta.get('rows')} ticks"
    try:
        st = (out / "rows.f64").stat()
    except OSError:
        return False, f"{site} has not started ticking (no {out / 'rows.f64'})"
    age_s = now_s - st.st_mtime
    if st.st_size == 0:
        return False, f"{site} has not recorded its first ticks (joining, or waiting for its peers)"
    if age_s > stale_s:
        return False, f"{site} stalled: its record has not grown for {age_s:.1f} s"
    return True, f"{site} ticking ({st.st_size} bytes recorded, {age_s:.1f} s ago)"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m teleop.apps.health", description=__doc__.splitlines()[0])
    p.add_argument("process", choices=("netem", "leader", "follower"))
    p.add_argument("--listen", default="tcp/0.0.0.0:7447", help="netem: the endpoint the proxy listens on")
    p.add_argument("--out", type=Path, help="a site: its output directory")
    p.add_argument("--stale", type=float, default=DEFAULT_STALE_S, help="a site: longest quiet record [s]")
    a = p.parse_args(argv)
    try:
        if a.process == "netem":
            ok, why = check_proxy(a.listen)
        elif a.out is None:
            p.error(f"{a.process}: --out is required")
        else:
            ok, why = check_site(a.process, a.out, a.stale)
    except UserError as exc:
        print(f"unhealthy: {exc}")
        return 1
    print(("healthy: " if ok else "unhealthy: ") + why)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
