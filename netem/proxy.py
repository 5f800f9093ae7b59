"""The netem proxy: the hub every state crosses, imposing per-direction delay, loss and dropouts.

It is the Zenoh router (the sites are its clients), subscribes to both sites' raw state keys,
and republishes each message on the other site's inbound key:
- lockstep: at once, stamped with its release time (a lost message becomes a drop notice, so
  the receiver's virtual time still advances);
- realtime: held until its release (send wall time + imposed delay), then forwarded; a lost
  message is not forwarded.
Release times come from netem.channel.release_ns (FIFO: never earlier than the previous release
of that direction), so a profile change applies to later messages only and never releases queued
ones early. Every message is logged to DIR/messages.csv.

Runtime control: a queryable on the run's control key answers {"op": "get"} and
{"op": "set", "direction": "d1"|"d2"|"both", "profile": SPEC}; an invalid profile is refused with
its validation error and the running one stays in force.
"""

import argparse
import csv
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from netem.channel import release_ns
from netem.profiles import DelayProfile, ProfileError, parse
from teleop import scenario, system, transport, wire

# Raw key of the sender -> (direction, receiving site).
ROUTES = {"leader": ("d2", "follower"), "follower": ("d1", "leader")}


@dataclass
class Direction:
    name: str
    profile: DelayProfile
    bound_s: float
    epoch: int = 0
    prev_release_ns: int = -1

    def schedule(self, send_ns: int) -> int:
        code, params, kt, kd = self.profile.compiled()
        self.prev_release_ns = int(release_ns(send_ns, code, params, kt, kd, self.prev_release_ns))
        return self.prev_release_ns


class Proxy:
    def __init__(self, rs: system.RunSpec, run_id: str, clock: str, out: Path):
        link = system.link(rs)
        T1, T2 = rs.bounds
        self.rs, self.run_id, self.clock = rs, run_id, clock
        self.mu = rs.scenario.delay.mu
        self.dirs = {"d1": Direction("d1", link.d1, T1), "d2": Direction("d2", link.d2, T2)}
        self.lock = threading.Lock()
        self.rejects = {s: wire.RejectCounter(run_id=run_id, sender=s) for s in ROUTES}
        self.counts = {d: {"sent": 0, "delivered": 0, "dropped": 0} for d in self.dirs}
        self.queues: dict[str, deque] = {d: deque() for d in self.dirs}
        out.mkdir(parents=True, exist_ok=True)
        self.log_fh = open(out / "messages.csv", "w", newline="")
        self.log = csv.writer(self.log_fh)
        self.log.writerow(["direction", "seq", "send_t_ns", "send_wall_ns", "recv_wall_ns", "release_ns",
                           "release_wall_ns", "forward_wall_ns", "dropped", "epoch"])
        self.last_sim_t = 0.0

    # Control plane (runs on a Zenoh thread).
    def control(self, request: bytes) -> bytes:
        try:
            req = wire.decode_obj(request)
        except wire.WireError as exc:
            return wire.encode_obj({"ok": False, "error": f"bad request: {exc}"})
        if req.get("op") == "get":
            return wire.encode_obj({"ok": True, **self.describe()})
        if req.get("op") != "set":
            return wire.encode_obj({"ok": False, "error": f"unknown op {req.get('op')!r} (get, set)"})
        which = req.get("direction")
        if which not in ("d1", "d2", "both"):
            return wire.encode_obj({"ok": False, "error": f"direction must be d1, d2 or both, got {which!r}"})
        spec = req.get("profile")
        if not isinstance(spec, str):
            return wire.encode_obj({"ok": False, "error": "profile must be an inline spec string"})
        names = ["d1", "d2"] if which == "both" else [which]
        try:
            new = {}
            for name in names:
                prof = parse(spec, name, self.rs.duration_s)
                prof.validate(name, self.dirs[name].bound_s, self.mu, self.rs.duration_s)
                new[name] = prof
        except ProfileError as exc:
            return wire.encode_obj({"ok": False, "error": str(exc)})
        with self.lock:
            for name, prof in new.items():
                self.dirs[name].profile = prof
                self.dirs[name].epoch += 1
        return wire.encode_obj({"ok": True, **self.describe()})

    def describe(self) -> dict:
        with self.lock:
            return {"run_id": self.run_id, "clock": self.clock,
                    "directions": {d.name: {"profile": d.profile.spec, "epoch": d.epoch, "bound_s": d.bound_s,
                                            **self.counts[d.name]} for d in self.dirs.values()},
                    "rejected": {s: r.rejected for s, r in self.rejects.items()}}

    def on_message(self, sender: str, item: transport.Received, outlets) -> None:
        msg = self.rejects[sender].try_decode(item.payload)
        if msg is None or msg.release_ns is not None or msg.dropped:
            return
        direction, _ = ROUTES[sender]
        with self.lock:
            d = self.dirs[direction]
            rel = d.schedule(msg.t_ns)
            epoch = d.epoch
        self.counts[direction]["sent"] += 1
        release_wall = msg.wall_ns + (rel - msg.t_ns)
        if self.clock == "lockstep":
            out = wire.StateMessage(msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, msg.pos, msg.vel,
                                    release_ns=rel, epoch=epoch)
            outlets[direction].put(wire.encode(out))
            self.counts[direction]["delivered"] += 1
            self._log(direction, msg, item.recv_wall_ns, rel, release_wall, time.time_ns(), False, epoch)
        else:
            self.queues[direction].append((release_wall, msg, item.recv_wall_ns, rel, epoch))

    def release_due(self, outlets) -> int | None:
        """Forward every held message whose release wall time has come; the next one's time, if any."""
        nxt = None
        for direction, q in self.queues.items():
            while q and q[0][0] <= time.time_ns():
                release_wall, msg, recv_wall, rel, epoch = q.popleft()
                out = wire.StateMessage(msg.run_id, msg.sender, msg.seq, msg.t_ns, msg.wall_ns, msg.pos, msg.vel,
                                        release_ns=rel, epoch=epoch)
                outlets[direction].put(wire.encode(out))
                self.counts[direction]["delivered"] += 1
                self._log(direction, msg, recv_wall, rel, release_wall, time.time_ns(), False, epoch)
            if q and (nxt is None or q[0][0] < nxt):
                nxt = q[0][0]
        return nxt

    def _log(self, direction, msg, recv_wall, rel, release_wall, forward_wall, dropped, epoch):
        self.log.writerow([direction, msg.seq, msg.t_ns, msg.wall_ns, recv_wall, rel, release_wall,
                           forward_wall, int(dropped), epoch])

    def close(self):
        self.log_fh.close()


def run(rs: system.RunSpec, run_id: str, clock: str, listen: tuple[str, ...], out: Path) -> int:
    proxy = Proxy(rs, run_id, clock, out)
    keys = transport.keys(run_id)
    conf = transport.make_config("router", (), listen)
    seen: set[str] = set()
    try:
        with transport.Link(conf) as link:
            inbox = link.subscribe(keys.raw("leader"), maxlen=65536)
            link.subscribe(keys.raw("follower"), inbox=inbox)
            outlets = {"d2": link.publisher(keys.delivered("follower")), "d1": link.publisher(keys.delivered("leader"))}
            link.serve(keys.control, proxy.control)
            presence = link.watch_alive(keys.alive_any)
            link.declare_alive(keys.alive("netem"))
            sender_of = {keys.raw("leader"): "leader", keys.raw("follower"): "follower"}
            while True:
                nxt = proxy.release_due(outlets) if clock == "realtime" else None
                timeout = 0.05 if nxt is None else max(0.0, min(0.05, (nxt - time.time_ns()) * 1e-9))
                item = inbox.get(timeout_s=timeout)
                if item is not None:
                    proxy.on_message(sender_of[item.key], item, outlets)
                    for extra in inbox.drain():
                        proxy.on_message(sender_of[extra.key], extra, outlets)
                names = presence.names()
                seen |= names & {"leader", "follower"}
                if seen == {"leader", "follower"} and not (names & seen) and not any(proxy.queues.values()):
                    return 0
    finally:
        proxy.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m netem", description="The netem proxy between the two sites.")
    p.add_argument("--scenario", type=Path, required=True)
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--case")
    p.add_argument("--setting", choices=scenario.SETTINGS)
    p.add_argument("--seed", type=int)
    p.add_argument("--duration", type=float)
    p.add_argument("--run-id", required=True)
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--connect", action="append", default=[], help="unused: the proxy is the hub")
    p.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    from teleop.cli import USER_ERRORS

    try:
        transport.keys(a.run_id)
        sc = scenario.load(a.scenario, a.overrides)
        rs = system.spec(sc, a.case, a.setting, a.seed, a.duration)
    except (ValueError, *USER_ERRORS) as exc:
        print(f"netem: error: {exc}", file=sys.stderr)
        return 2
    transport.install_sigterm_handler()
    try:
        return run(rs, a.run_id, a.clock, tuple(a.listen) or (transport.DEFAULT_ENDPOINT,), a.out)
    except transport.TransportError as exc:
        print(f"netem: {exc}", file=sys.stderr)
        return 1
